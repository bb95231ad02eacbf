"""Compare two sets of ``momagen.search`` runs array for array: did a change keep behaviour?

    python tools/compare_runs.py BEFORE AFTER [--same-path OLD_ROOT NEW_ROOT ...]

``BEFORE`` and ``AFTER`` each hold one folder per run (``<run>/dataset.hdf5`` and ``<run>/stats.json``,
as ``momagen.search --out`` writes them), made with the same commands and seeds. For every run it
checks that the two datasets have the same groups and arrays (``numpy.array_equal``, bit for bit),
the same attributes, and that the stats' ``attempt_log`` agree attempt by attempt on every field
both have (success, failure class, phase, reason, steps, visibility; the seconds are left out, and a
field only the newer run writes is not a difference). ``--same-path`` names checkout
roots that may differ between the runs (datasets record the task's path). Prints one line per run
and ``IDENTICAL`` or the differences; exits 1 when anything differs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import h5py
import numpy as np


def _names(f: h5py.File) -> list[str]:
    out: list[str] = []
    f.visit(out.append)
    return out


def compare_run(a: Path, b: Path, roots: list[str]) -> tuple[list[str], str]:
    """The differences between runs ``a`` and ``b``, and a one-line summary of ``a``."""
    def norm(v):
        if isinstance(v, str):
            for root in roots:
                v = v.replace(root, "<checkout>")
        return v

    diffs: list[str] = []
    with h5py.File(a / "dataset.hdf5", "r") as fa, h5py.File(b / "dataset.hdf5", "r") as fb:
        names_a, names_b = _names(fa), _names(fb)
        if names_a != names_b:
            diffs.append(f"groups and datasets differ: {sorted(set(names_a) ^ set(names_b))[:5]}")
        arrays = 0
        for name in ["/", *(n for n in names_a if n in fb)]:
            oa, ob = fa[name], fb[name]
            if isinstance(oa, h5py.Dataset):
                arrays += 1
                if oa.shape != ob.shape or not np.array_equal(oa[()], ob[()]):
                    diffs.append(f"{name}: arrays differ")
            for key in oa.attrs:
                if key not in ob.attrs or not np.array_equal(np.asarray(norm(oa.attrs[key])), np.asarray(norm(ob.attrs[key]))):
                    diffs.append(f"{name}: attribute {key} differs")
        demos = len(fa["data"]) if "data" in fa else 0
    stats_a, stats_b = (json.loads((r / "stats.json").read_text()) for r in (a, b))

    def log(stats: dict, keys: set[str]) -> list[dict]:
        return [{k: v for k, v in e.items() if k in keys} for e in stats["attempt_log"]]

    # Keys one side added (a new field of the log) are not differences; every shared key must agree.
    shared = ({k for e in stats_a["attempt_log"] for k in e} & {k for e in stats_b["attempt_log"] for k in e}) - {"seconds"}
    for ea, eb in zip(log(stats_a, shared), log(stats_b, shared)):
        if ea != eb:
            diffs.append(f"attempt {ea['attempt']} differs: {ea} vs {eb}")
    if len(stats_a["attempt_log"]) != len(stats_b["attempt_log"]):
        diffs.append("different numbers of attempts")
    return diffs, f"{demos} demos, {arrays} arrays, {len(stats_a['attempt_log'])} attempts"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--same-path", nargs="*", default=[], metavar="ROOT",
                        help="checkout roots the two runs may differ in (recorded task paths)")
    args = parser.parse_args(argv)
    runs = sorted(p.name for p in args.before.iterdir() if (p / "dataset.hdf5").is_file())
    if not runs:
        print(f"no runs (folders with dataset.hdf5) in {args.before}", file=sys.stderr)
        return 2
    total = 0
    for run in runs:
        if not (args.after / run / "dataset.hdf5").is_file():
            print(f"{run}: missing in {args.after}")
            total += 1
            continue
        diffs, summary = compare_run(args.before / run, args.after / run, args.same_path)
        print(f"{run}: {summary}" + (f", {len(diffs)} differences" if diffs else ", identical"))
        for d in diffs[:10]:
            print(f"  {d}")
        total += len(diffs)
    print("IDENTICAL" if total == 0 else f"{total} DIFFERENCES")
    return 0 if total == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
