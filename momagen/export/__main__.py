"""``python -m momagen.export DATASET.hdf5 --format lerobot|robomimic --out PATH``: the command; the
exports are :mod:`momagen.export.robomimic` and :mod:`momagen.export.lerobot`."""

from __future__ import annotations

import argparse
from pathlib import Path

from momagen.cli import run
from momagen.errors import UnknownNameError
from momagen.export.lerobot import export_lerobot
from momagen.export.robomimic import complete_for_robomimic

FORMATS = ("lerobot", "robomimic")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m momagen.export",
                                     description="Export a dataset: robomimic-complete HDF5 or LeRobotDataset v3.0.")
    parser.add_argument("dataset", type=Path, help="a momagen dataset (HDF5, robomimic layout)")
    parser.add_argument("--format", required=True, help=f"one of: {', '.join(FORMATS)}")
    parser.add_argument("--out", type=Path, required=True,
                        help="new file (robomimic) or folder (lerobot); it must not exist")
    parser.add_argument("--valid-fraction", type=float, default=0.1,
                        help="robomimic: fraction of demos in mask/valid (default 0.1, rounded down)")
    parser.add_argument("--split-seed", type=int, default=0, help="robomimic: seed of the train/valid split (default 0)")
    parser.add_argument("--task", default=None,
                        help="lerobot: the episodes' task string (default: the task's description in task.yaml)")
    args = parser.parse_args(argv)
    if args.format not in FORMATS:
        raise UnknownNameError("export format", args.format, FORMATS)
    if args.format == "robomimic":
        print(complete_for_robomimic(args.dataset, args.out, args.valid_fraction, args.split_seed).line())
    else:
        print(export_lerobot(args.dataset, args.out, args.task).line())
    return 0


if __name__ == "__main__":
    run(main)
