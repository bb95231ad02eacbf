"""Open-loop replay of generated datasets: the share of demos that replay to success.

    python benchmarks/bench_replay.py DIR|FILE [...] [--max-per-file N] [--grasp-mode physical|assisted]
        [--backend NAME]

Finds every ``dataset.hdf5`` under the given folders (a search output or an experiment grid),
replays each demo's actions open loop from its recorded initial scene with the backend settings it
was made with (``momagen.replay``, in a fresh scene per demo; ``--grasp-mode`` replaces the grasp
model, e.g. to replay assisted data with physical grasps, which ``momagen.replay`` warns about;
``--backend`` replays on another backend than the recorded one, e.g. PyBullet source demos on
SAPIEN) and prints one JSON object: ``{demos, succeeded, rate, grasp_mode, backend, by_task: {task:
[succeeded, demos]}, recorded_grasp_modes: {mode: demos}, recorded_backends: {name: demos}, failures:
[{file, demo, reason, max_deviation_m, deviation_step}]}``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from momagen.io.demos import list_demos, load_demo
from momagen.io.replay import backend_config_for, replay_demo
from momagen.sim_backends import available_backends
from momagen.sim_backends.base import GRASP_MODES
from momagen.taskspec.task import load_task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path)
    parser.add_argument("--max-per-file", type=int, default=None, help="replay at most N demos of each file")
    parser.add_argument("--grasp-mode", choices=GRASP_MODES, default=None, help="default: as each file was made")
    parser.add_argument("--backend", choices=available_backends(), default=None, help="default: as each file was made")
    args = parser.parse_args()
    files = sorted(f for d in args.dirs for f in ([d] if d.is_file() else d.rglob("dataset.hdf5")))
    tasks: dict[str, object] = {}
    by_task: dict[str, list[int]] = {}
    failures = []
    recorded: dict[str, int] = {}
    recorded_backends: dict[str, int] = {}
    for path in files:
        names = list_demos(path)[: args.max_per_file]
        for i in range(len(names)):
            demo = load_demo(path, i)
            name = str(demo.attrs.get("task"))
            task = tasks.setdefault(name, load_task(name))
            config = backend_config_for(demo)
            recorded[config.grasp_mode] = recorded.get(config.grasp_mode, 0) + 1
            if args.grasp_mode is not None:
                config = replace(config, grasp_mode=args.grasp_mode)
            made_on = str(demo.attrs.get("backend") or "pybullet")
            recorded_backends[made_on] = recorded_backends.get(made_on, 0) + 1
            result = replay_demo(demo, task, args.backend, config=config)
            counts = by_task.setdefault(name, [0, 0])
            counts[0] += int(result.success)
            counts[1] += 1
            if not result.success:
                failures.append({"file": str(path), "demo": i, "reason": result.reason,
                                 "max_deviation_m": result.summary()["max_deviation_m"],
                                 "deviation_step": result.deviation_step})
    demos = sum(n for _, n in by_task.values())
    succeeded = sum(s for s, _ in by_task.values())
    print(json.dumps({"demos": demos, "succeeded": succeeded, "rate": round(succeeded / demos, 4) if demos else None,
                      "grasp_mode": args.grasp_mode or "as recorded", "backend": args.backend or "as recorded",
                      "by_task": by_task, "recorded_grasp_modes": recorded, "recorded_backends": recorded_backends,
                      "failures": failures}))


if __name__ == "__main__":
    main()
