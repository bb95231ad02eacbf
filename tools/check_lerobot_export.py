"""Load a ``python -m momagen.export --format lerobot`` folder with lerobot's own ``LeRobotDataset`` and
read the first and last frame of every episode (videos decoded by lerobot).

lerobot needs Python 3.12, which momagen's virtualenv is not, so run this from a separate one::

    python3.12 -m venv /tmp/lerobot-env && /tmp/lerobot-env/bin/pip install "lerobot[dataset]==0.6.1"
    /tmp/lerobot-env/bin/python tools/check_lerobot_export.py EXPORT_DIR

Exit 0 when every check holds, 1 when one fails, 2 when lerobot is missing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _dataset_class():
    """lerobot's ``LeRobotDataset`` class, or the ImportError that says why it cannot be had."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as exc:
        try:  # lerobot before 0.4 kept its datasets under lerobot.common
            from lerobot.common.datasets.lerobot_dataset import LeRobotDataset
        except ImportError:
            return exc
    return LeRobotDataset


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="the exported folder (it holds meta/info.json)")
    args = parser.parse_args()
    LeRobotDataset = _dataset_class()
    if isinstance(LeRobotDataset, ImportError):
        print(f"error: lerobot's LeRobotDataset cannot be imported in {sys.executable} (Python "
              f"{sys.version.split()[0]}): {LeRobotDataset}. It needs Python 3.12 and lerobot[dataset]: see the "
              "docstring of tools/check_lerobot_export.py", file=sys.stderr)
        return 2
    info = json.loads((args.root / "meta/info.json").read_text())
    ds = LeRobotDataset(repo_id=f"momagen/{args.root.name}", root=args.root)
    problems = []
    if (ds.num_episodes, ds.num_frames, len(ds)) != (info["total_episodes"],) + (info["total_frames"],) * 2:
        problems.append(f"{ds.num_episodes} episodes / {ds.num_frames} frames, info.json says "
                        f"{info['total_episodes']} / {info['total_frames']}")
    cameras = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    for e in range(ds.num_episodes):
        start, stop = (int(ds.meta.episodes[e][k]) for k in ("dataset_from_index", "dataset_to_index"))
        for i, frame_index in ((start, 0), (stop - 1, stop - 1 - start)):
            item = ds[i]
            if int(item["episode_index"]) != e or int(item["frame_index"]) != frame_index:
                problems.append(f"frame {i}: episode {int(item['episode_index'])} frame {int(item['frame_index'])}, "
                                f"expected episode {e} frame {frame_index}")
            for key in cameras:
                h, w, c = info["features"][key]["shape"]
                if tuple(item[key].shape) != (c, h, w):
                    problems.append(f"frame {i}: {key} has shape {tuple(item[key].shape)}, expected {(c, h, w)}")
            if not isinstance(item.get("task"), str) or not item["task"]:
                problems.append(f"frame {i}: no task string ({item.get('task')!r})")
    for p in problems:
        print(f"FAIL {p}")
    print(json.dumps({"root": str(args.root), "episodes": ds.num_episodes, "frames": ds.num_frames,
                      "cameras": cameras, "fps": ds.fps, "ok": not problems}))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
