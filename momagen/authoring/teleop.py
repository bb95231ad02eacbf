"""Keyboard teleoperation: key events in, 21-D absolute-target actions out.

The GUI loop lives in ``tools/teleop.py`` (PyBullet GUI window); everything that decides what a
key does is here, so it can be tested without a display. Keys (held keys repeat every step):

======================  ==========================================================
W / S, A / D, Q / E     base forward / back, left / right (robot frame), turn left / right
1 / 2                   select the left / right arm
I / K, J / L, U / O     selected hand +x / -x, +y / -y, +z / -z in the robot frame
Z / X, C / V, B / N     selected hand roll, pitch, yaw (+ / -) about its own axes
T / G, Y / H            torso crouch / stand, torso yaw left / right
SPACE                   toggle the selected gripper (open / close)
ENTER                   start recording; again: stop and save the demo
BACKSPACE               discard the recording in progress
ESC                     quit
======================  ==========================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from momagen.planning.kinematics import Kinematics
from momagen.world.geometry import rpy_to_matrix

KEY_DOWN, KEY_TRIGGERED = 1, 2  # pybullet's KEY_IS_DOWN and KEY_WAS_TRIGGERED bits
KEY_ENTER, KEY_BACKSPACE, KEY_SPACE, KEY_ESC = 65309, 65288, 32, 27  # pybullet's B3G_RETURN, B3G_BACKSPACE


@dataclass(frozen=True)
class Rates:
    """Jog speeds: base m/s and rad/s, hand m/s and rad/s, torso rad/s."""

    base_mps: float = 0.4
    base_radps: float = 0.8
    hand_mps: float = 0.12
    hand_radps: float = 0.8
    torso_radps: float = 0.4


BASE_KEYS = {"w": (1, 0, 0), "s": (-1, 0, 0), "a": (0, 1, 0), "d": (0, -1, 0), "q": (0, 0, 1), "e": (0, 0, -1)}
HAND_KEYS = {"i": (0, 1), "k": (0, -1), "j": (1, 1), "l": (1, -1), "u": (2, 1), "o": (2, -1),
             "z": (3, 1), "x": (3, -1), "c": (4, 1), "v": (4, -1), "b": (5, 1), "n": (5, -1)}
TORSO_KEYS = {"t": ("crouch", 1), "g": ("crouch", -1), "y": ("yaw", 1), "h": ("yaw", -1)}


@dataclass
class TeleopState:
    """What the operator commands: a full joint target, gripper commands, the selected arm."""

    q: np.ndarray
    grippers: list[float] = field(default_factory=lambda: [-1.0, -1.0])
    side: str = "left"
    recording: bool = False
    events: list[str] = field(default_factory=list)  # "start", "save", "discard", "quit", "ik_failed:<side>"


class KeyboardTeleop:
    """Turns one control step's key events into the next action (absolute targets)."""

    def __init__(self, kin: Kinematics, q0: np.ndarray, dt: float, rates: Rates = Rates(),
                 rng: np.random.Generator | None = None) -> None:
        self.kin, self.spec, self.dt, self.rates = kin, kin.spec, dt, rates
        self.state = TeleopState(q=np.array(q0, dtype=float))
        self.rng = rng or np.random.default_rng(0)

    def step(self, events: dict[int, int]) -> np.ndarray:
        """Apply the key events of one step (pybullet's ``getKeyboardEvents()`` dict) and return the action."""
        s, spec = self.state, self.spec
        s.events.clear()
        down = {k for k, v in events.items() if v & KEY_DOWN}
        pressed = {k for k, v in events.items() if v & KEY_TRIGGERED}
        if KEY_ESC in pressed:
            s.events.append("quit")
        if ord("1") in pressed:
            s.side = "left"
        if ord("2") in pressed:
            s.side = "right"
        if KEY_SPACE in pressed:
            i = 0 if s.side == "left" else 1
            s.grippers[i] = -s.grippers[i]
        if KEY_ENTER in pressed:
            s.events.append("save" if s.recording else "start")
            s.recording = not s.recording
        if KEY_BACKSPACE in pressed and s.recording:
            s.events.append("discard")
            s.recording = False
        self._jog_base({chr(k) for k in down if 0 < k < 256})
        self._jog_torso({chr(k) for k in down if 0 < k < 256})
        self._jog_hand({chr(k) for k in down if 0 < k < 256})
        return spec.action_from_q(s.q, (s.grippers[0], s.grippers[1]))

    def _jog_base(self, keys: set[str]) -> None:
        v = np.zeros(3)
        for k in keys & set(BASE_KEYS):
            v += BASE_KEYS[k]
        if not v.any():
            return
        base = self.spec.group_indices("base")
        yaw = self.state.q[base[2]]
        c, s_ = math.cos(yaw), math.sin(yaw)
        dx, dy = self.rates.base_mps * self.dt * v[0], self.rates.base_mps * self.dt * v[1]
        self.state.q[base] += [c * dx - s_ * dy, s_ * dx + c * dy, self.rates.base_radps * self.dt * v[2]]

    def _jog_torso(self, keys: set[str]) -> None:
        torso = self.spec.group_indices("torso")
        lo, hi = self.spec.limits(self.spec.joint_groups["torso"])
        d = np.zeros(len(torso))
        step = self.rates.torso_radps * self.dt
        for k in keys & set(TORSO_KEYS):
            what, sign = TORSO_KEYS[k]
            if what == "crouch":  # knee forward, hip back, waist forward: the eyes go down, the chest stays upright
                d[:3] += sign * step * np.array([1.0, -2.0, 1.0])
            else:
                d[3] += sign * step
        if d.any():
            self.state.q[torso] = np.clip(self.state.q[torso] + d, lo, hi)

    def _jog_hand(self, keys: set[str]) -> None:
        twist = np.zeros(6)
        for k in keys & set(HAND_KEYS):
            axis, sign = HAND_KEYS[k]
            twist[axis] += sign
        if not twist.any():
            return
        s, spec = self.state, self.spec
        frame = spec.arms[s.side].eef_frame
        T = self.kin.fk(s.q, frame)
        T_base = self.kin.fk(s.q, spec.base_link)
        target = T.copy()
        target[:3, 3] += T_base[:3, :3] @ (self.rates.hand_mps * self.dt * twist[:3])
        a = self.rates.hand_radps * self.dt * twist[3:]
        target[:3, :3] = T[:3, :3] @ rpy_to_matrix(a[0], a[1], a[2])
        result = self.kin.solve_arm(s.side, target, s.q, self.rng)
        if result.success:
            s.q = result.q
        else:
            s.events.append(f"ik_failed:{s.side}")
