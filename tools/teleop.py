"""Keyboard teleoperation in the PyBullet GUI, recording demos in momagen's format.

    python tools/teleop.py --task pick_cup [--out my_demo.hdf5] [--grasp-mode physical|assisted]

Needs a display. The keys are listed in :mod:`momagen.authoring.teleop` (and printed at start): drive the
base with W/A/S/D/Q/E, jog the selected hand with I/K/J/L/U/O (rotations Z/X/C/V/B/N), pick the
arm with 1/2, toggle its gripper with SPACE, ENTER starts and stops a recording, BACKSPACE
discards it, ESC quits. Each saved recording is appended to ``--out`` as ``data/demo_<i>`` (the
layout of :mod:`momagen.io.demos`); annotate its phases in the task's ``task.yaml`` and check
them with ``python -m momagen.lint``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import pybullet as p

from momagen.authoring import teleop
from momagen.cli import run
from momagen.errors import MomagenError
from momagen.io.demos import DatasetInfo, DemoWriter, StepRecorder, scene_to_dict
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import make_backend
from momagen.tamp.config import GenerationConfig
from momagen.taskspec.task import available_tasks, load_task

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", required=True, help=f"one of {', '.join(available_tasks())}")
    parser.add_argument("--out", type=Path, default=Path("teleop_demos.hdf5"))
    parser.add_argument("--grasp-mode", default="", choices=["physical", "assisted"],
                        help="default: the task's (sim: grasp_mode in task.yaml; physical unless it says otherwise)")
    args = parser.parse_args()
    if not os.environ.get("DISPLAY"):
        raise MomagenError("tools/teleop.py needs a display (DISPLAY is not set); record on a desktop machine")
    task = load_task(args.task)
    config = task.backend_config(**GenerationConfig(grasp_mode=args.grasp_mode).backend_overrides(), gui=True)
    print(teleop.__doc__)
    with make_backend("pybullet", task.robot, config) as backend:
        backend.load_scene(task.scene)
        kin = Kinematics(task.robot)
        pad = teleop.KeyboardTeleop(kin, backend.joint_positions(), backend.control_dt)
        info = DatasetInfo(task=task.name, robot=task.robot.name, backend="pybullet", backend_config=config.to_dict(),
                           control_hz=config.control_hz, task_path=os.path.relpath(task.path, REPO), method="teleop",
                           scene=scene_to_dict(task.scene)).for_backend(backend)
        recorder: StepRecorder | None = None
        with DemoWriter(args.out, info, mode="a" if args.out.exists() else "w") as writer:
            while True:
                t0 = time.perf_counter()
                action = pad.step(p.getKeyboardEvents(physicsClientId=backend.client))
                if "quit" in pad.state.events:
                    break
                if "start" in pad.state.events:
                    backend.load_scene(task.scene)  # a recording starts from the task's initial scene
                    pad = teleop.KeyboardTeleop(kin, backend.joint_positions(), backend.control_dt)
                    pad.state.recording = True
                    recorder = StepRecorder(backend, task.robot)
                    print("recording ...")
                if "discard" in pad.state.events:
                    recorder = None
                    print("recording discarded")
                if "save" in pad.state.events and recorder is not None and len(recorder):
                    name = writer.append(recorder.finish())
                    print(f"saved {args.out}:{name} ({len(recorder)} steps)")
                    recorder = None
                if recorder is not None:
                    recorder.record(action)
                else:
                    backend.step(action)
                time.sleep(max(0.0, backend.control_dt - (time.perf_counter() - t0)))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    run(main)
