"""``python -m momagen.merge A B ... --out C``: one dataset from several of the same task, robot and settings.

Each input is a ``dataset.hdf5`` (or a run folder holding one). They must agree on every setting
that decides what a demo is (:data:`SAME`: task, robot, backend and its settings, control rate,
level, method, generation config, rendered observations); the seed may differ. The demos of ``A``
come first, then those of ``B``, ..., renumbered ``demo_0`` .. ``demo_<n-1>``, each read (so its
checksums are verified) and copied whole with its attributes and filters. ``C``'s root attributes
are ``A``'s, with ``seed`` -1 when the inputs' seeds differ and ``merged_from`` listing each input
with its seed and number of demos. ``C`` is written under a temporary name and appears only when
complete (:func:`momagen.io.staging.staged`); it is never overwritten.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import h5py

from momagen.cli import ArgumentParser
from momagen.errors import MomagenError
from momagen.io.demos import LIBVER, list_demos, load_demo, read_array, read_attrs
from momagen.io.staging import require_new, staged

SAME = ("format", "task", "robot", "backend", "backend_config", "control_hz", "level", "method", "config",
        "render_obs")


def dataset_of(path: Path) -> Path:
    return path / "dataset.hdf5" if path.is_dir() else path


def check_compatible(paths: Sequence[Path]) -> list[dict]:
    """Each input's decoded root attributes; an input that differs from the first in a :data:`SAME`
    setting is a :class:`MomagenError` naming both files and the setting."""
    attrs = []
    for path in paths:
        list_demos(path)  # a missing, unreadable or non-demo file is reported here, naming it
        with h5py.File(path, "r") as f:
            attrs.append(read_attrs(f.attrs, path) | {k: v for k, v in read_attrs(f["data"].attrs, path).items()
                                                      if k == "render_obs"})
    for path, a in zip(paths[1:], attrs[1:]):
        for key in SAME:
            if a.get(key) != attrs[0].get(key):
                raise MomagenError(f"cannot merge {path} with {paths[0]}: they differ in {key} "
                                   f"({a.get(key)!r:.80} vs {attrs[0].get(key)!r:.80}); only datasets of the same "
                                   f"task, robot and settings can be merged")
    return attrs


def _verify(path: Path, group: h5py.Group) -> None:
    """Read every array of a demo group (rendered observations included): checksums are checked."""
    group.visititems(lambda name, obj: read_array(obj, path) if isinstance(obj, h5py.Dataset) else None)


def merge(inputs: Sequence[Path], out: Path) -> int:
    """Write the demos of ``inputs`` into the new file ``out``; returns the number of demos."""
    paths = [dataset_of(Path(p)) for p in inputs]
    attrs = check_compatible(paths)
    require_new(out)
    seeds = {a.get("seed") for a in attrs}
    merged_from = []
    total = 0
    with staged(out) as tmp:
        with h5py.File(tmp, "w", libver=LIBVER) as dst, h5py.File(paths[0], "r") as first:
            for key, value in first.attrs.items():
                dst.attrs[key] = value
            data = dst.create_group("data")
            for key, value in first["data"].attrs.items():
                data.attrs[key] = value
            for path, a in zip(paths, attrs):
                names = list_demos(path)
                with h5py.File(path, "r") as src:
                    for i, name in enumerate(names):
                        load_demo(path, i)
                        _verify(path, src["data"][name])
                        src.copy(src["data"][name], data, name=f"demo_{total}")
                        total += 1
                merged_from.append({"file": str(path), "seed": a.get("seed"), "demos": len(names)})
            data.attrs["total"] = int(sum(data[k].attrs["num_samples"] for k in data))
            for g in (dst, data):
                g.attrs["merged_from"] = json.dumps(merged_from)
                if len(seeds) > 1:
                    g.attrs["seed"] = -1
    return total


def main(argv: Sequence[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m momagen.merge", description=__doc__.split("\n")[0])
    parser.add_argument("inputs", type=Path, nargs="+", help="datasets (dataset.hdf5 or run folders), in order")
    parser.add_argument("--out", type=Path, required=True, help="the merged dataset (a new .hdf5 file)")
    args = parser.parse_args(argv)
    if len(args.inputs) < 2:
        parser.error("give at least two datasets to merge")
    try:
        n = merge(args.inputs, args.out)
    except OSError as exc:
        raise MomagenError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    print(f"{n} demos from {len(args.inputs)} datasets -> {args.out}")
    return 0
