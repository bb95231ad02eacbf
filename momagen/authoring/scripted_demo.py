"""``python -m momagen.authoring.scripted_demo``: the robot drives to a table while looking at a cup, picks it up.

A scripted run of the foundation pieces end to end: the scene file, the PyBullet backend, the
pinocchio look-at and arm IK, physical grasping, camera rendering and rerun logging. It writes

* ``demo.mp4`` - the eyes camera beside a third-person view,
* ``demo.rrd`` - a rerun recording (robot, scene and eyes images on the ``sim`` timeline),
* ``summary.json`` - what happened (cup lift in m, whether it is held, steps, timings).

``make scripted-demo`` runs it.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from momagen.authoring.scripted import Grippers, IKFailed, T_world_side_grasp, actions_for, hold, solve_or_raise
from momagen.cli import run
from momagen.io.rerun_log import Recorder
from momagen.io.video import CAMERA_PX, SideBySideVideo
from momagen.planning.kinematics import Kinematics
from momagen.planning.motion import joint_ramp
from momagen.sim_backends import BackendConfig, SimBackend, available_backends, make_backend
from momagen.world.geometry import yaw_of
from momagen.world.robot import RobotSpec, load_robot
from momagen.world.scene import SceneSpec, load_scene

log = logging.getLogger(__name__)
DEMO_ROOM = Path(__file__).resolve().parents[1] / "scenes" / "demo_room.yaml"
SIDE = "left"


@dataclass
class Run:
    """Steps the backend and records what a viewer needs; one instance per demo run."""

    backend: SimBackend
    spec: RobotSpec
    recorder: Recorder | None
    video: SideBySideVideo | None
    frame_every: int
    step: int = 0
    frames: int = 0
    render_s: float = 0.0
    phase_steps: dict[str, int] = field(default_factory=dict)

    def execute(self, phase: str, actions: np.ndarray) -> None:
        log.info("%s: %d steps", phase, len(actions))
        self.phase_steps[phase] = len(actions)
        if self.recorder:
            self.recorder.set_time("sim", self.step)
            self.recorder.log_text("world/robot/phase", phase)
        for a in actions:
            self.backend.step(a)
            self.step += 1
            if self.step % self.frame_every == 0:
                self.record()

    def record(self) -> None:
        t0 = time.perf_counter()
        eyes = self.backend.render(self.spec.head_camera, CAMERA_PX, CAMERA_PX)
        if self.video is not None:
            self.video.add(self.backend, {self.spec.head_camera: eyes.rgb})
        if self.recorder:
            self.recorder.set_time("sim", self.step)
            self.recorder.log_link_poses({link: self.backend.link_pose(link) for link in self.recorder.robot_links})
            self.recorder.log_body_poses({n: self.backend.object_pose(n) for n in self.backend.object_names})
            self.recorder.log_camera("world/robot/cameras/eyes", eyes)
        self.frames += 1
        self.render_s += time.perf_counter() - t0


def pick_cup(run_: Run, kin: Kinematics, scene: SceneSpec, rng: np.random.Generator, cup: str = "cup") -> dict[str, float]:
    """Drive next to the cup while looking at it, untuck, grasp it from the side and lift it 10 cm."""
    spec, backend = run_.spec, run_.backend
    dt = backend.control_dt
    open_, closed = Grippers(), Grippers(left=1.0) if SIDE == "left" else Grippers(right=1.0)
    T_cup = backend.object_pose(cup)
    cup_height = float(scene.body(cup).params["height"])
    center = T_cup[:3, 3] + np.array([0.0, 0.0, 0.45 * cup_height])
    z0 = float(T_cup[2, 3])

    # Where to stand: the first base pose (straight approach along +x) from which IK reaches both
    # the pregrasp and the grasp. A scripted choice; the generator samples and ranks these.
    q = backend.joint_positions()
    grasp, pre = T_world_side_grasp(center, 0.0), T_world_side_grasp(center, 0.0, standoff_m=0.12)
    lateral = 0.2 if SIDE == "left" else -0.2
    q_untucked = spec.keyframe_q("untucked")
    for standoff in (0.55, 0.6, 0.5, 0.65, 0.45):
        q_stand = q_untucked.copy()
        q_stand[spec.group_indices("base")] = [center[0] - standoff, center[1] - lateral, 0.0]
        try:
            q_pre = solve_or_raise(kin, SIDE, pre, q_stand, rng, with_torso=True)
            q_grasp = solve_or_raise(kin, SIDE, grasp, q_pre, rng)
            break
        except IKFailed as exc:
            log.info("standoff %.2f m: %s", standoff, exc)
    else:
        raise IKFailed("no base pose in front of the cup reaches it; is the cup on the table?")

    # 1. Drive there, torso aiming the eyes at the cup at every waypoint (soft visibility).
    base_idx = spec.group_indices("base")
    q_there = q.copy()
    q_there[base_idx] = q_stand[base_idx]
    looked, q_look = [], q.copy()
    for q_wp in joint_ramp(spec, q, q_there, dt):
        q_look = q_look.copy()
        q_look[base_idx] = q_wp[base_idx]
        result = kin.solve_look_at(center, q_look, rng)
        if result.success:  # otherwise keep the last torso pose: looking is a soft goal
            q_look = result.q
        looked.append(q_look)
    run_.execute("drive_and_look", actions_for(spec, np.array(looked), open_))
    q = looked[-1]

    # 2. Untuck, 3. pregrasp (arm + torso), 4. straight approach, 5. close, 6. lift, 7. hold.
    untuck = q_untucked.copy()
    untuck[base_idx] = q[base_idx]
    untuck[spec.group_indices("torso")] = q[spec.group_indices("torso")]
    run_.execute("untuck", actions_for(spec, joint_ramp(spec, q, untuck, dt), open_))
    run_.execute("to_pregrasp", actions_for(spec, joint_ramp(spec, untuck, q_pre, dt), open_))
    run_.execute("approach", actions_for(spec, joint_ramp(spec, q_pre, q_grasp, dt, speed=0.25), open_))
    run_.execute("close", hold(spec, q_grasp, closed, int(1.0 / dt)))
    lift = grasp.copy()
    lift[2, 3] += 0.12
    q_lift = solve_or_raise(kin, SIDE, lift, q_grasp, rng)
    run_.execute("lift", actions_for(spec, joint_ramp(spec, q_grasp, q_lift, dt, speed=0.25), closed))
    run_.execute("hold", hold(spec, q_lift, closed, int(1.0 / dt)))
    return {"cup_lift_m": float(backend.object_pose(cup)[2, 3] - z0),
            "cup_yaw_change_rad": float(yaw_of(backend.object_pose(cup)) - yaw_of(T_cup))}


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m momagen.authoring.scripted_demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/scripted_demo"), help="output folder (files are replaced)")
    parser.add_argument("--backend", default="pybullet", help=f"simulator backend ({', '.join(available_backends())})")
    parser.add_argument("--grasp-mode", default="physical", choices=["physical", "assisted"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frame-every", type=int, default=2, help="render every N control steps (video at 30/N fps)")
    parser.add_argument("--no-video", action="store_true", help="skip the mp4 (faster)")
    args = parser.parse_args()

    t0 = time.perf_counter()
    spec = load_robot("r1")
    scene = load_scene(DEMO_ROOM)
    backend = make_backend(args.backend, spec, BackendConfig(grasp_mode=args.grasp_mode))
    args.out.mkdir(parents=True, exist_ok=True)
    with backend, Recorder(args.out / "demo.rrd", app_id="momagen_demo") as recorder:
        backend.load_scene(scene)
        recorder.log_scene(scene)
        recorder.log_robot_model(spec)
        video = None if args.no_video else SideBySideVideo(args.out / "demo.mp4",
                                                           round(1.0 / (backend.control_dt * args.frame_every)))
        run_ = Run(backend, spec, recorder, video, args.frame_every)
        try:
            result = pick_cup(run_, Kinematics(spec), scene, np.random.default_rng(args.seed))
        finally:
            if video is not None:
                video.close()
        held = backend.held_object(SIDE)
    summary = {**result, "held": held, "steps": run_.step, "frames": run_.frames,
               "render_s": round(run_.render_s, 2), "total_s": round(time.perf_counter() - t0, 2),
               "phase_steps": run_.phase_steps, "backend": args.backend, "grasp_mode": args.grasp_mode}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary))
    print(f"wrote {args.out / 'demo.mp4'}, {args.out / 'demo.rrd'} (open with: rerun {args.out / 'demo.rrd'})")
    return 0 if held == "cup" and result["cup_lift_m"] >= 0.1 else 1


if __name__ == "__main__":
    run(main)
