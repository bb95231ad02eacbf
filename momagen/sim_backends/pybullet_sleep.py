"""Resting bodies sleep in PyBullet, and restores still put every body back exactly.

Most of a control step's physics is the contact rows of objects that just stand on furniture (in
``demo_room`` the plate's foot ring, the chair's legs, the cup and the plant pot give 56 contact
points, about 45 % of the physics time with the robot moving). Bullet can skip a body that is
asleep ("deactivated": it is not integrated and its contacts are not solved) until something awake
touches it. :class:`Sleepers` decides when a body sleeps and keeps that decision repeatable:

* A dynamic body sleeps after ``rest_steps`` control steps in a row at rest (linear and angular
  speed with ``|v|^2 + |w|^2 < REST_SPEED^2``) while it is not held, touched by the robot, or
  touching a body that is (transitively: a cup on a held plate stays awake). Such a body is kept
  awake: Bullet freezes a sleeping body as soon as nothing awake touches it, so a cup held still
  in the air and then let go, or a parcel on the base when the base drives away, would float.
* Bullet wakes a sleeping body when an awake one (the robot, a falling object) touches it and moves
  it faster than ``REST_SPEED``; its own rule (asleep after 2 s below ``REST_SPEED``) acts too.
* A body moved by hand (``set_object_pose``) is woken (it may then wait one physics step before it
  falls).
* Bullet's sleep timers and sleep flags cannot be read or set, and a woken body only starts moving
  one physics step later. So a state cannot carry them: the backend's restore re-runs the calls
  since the load instead (see ``PyBulletBackend.restore_state``), which gives them back exactly.
"""

from __future__ import annotations

from collections.abc import Iterable

import pybullet as p

REST_SPEED = 5e-3
"""A body slower than this (m/s and rad/s combined, ``sqrt(|v|^2 + |w|^2)``) is at rest. Bodies
standing on furniture settle to ~1e-5 m/s and ~3e-4 rad/s within 0.2 s."""
_ENABLE = p.ACTIVATION_STATE_ENABLE_SLEEPING
_KEEP_AWAKE = p.ACTIVATION_STATE_DISABLE_SLEEPING | p.ACTIVATION_STATE_WAKE_UP


class Sleepers:
    """Sleep bookkeeping of the dynamic bodies ``uids`` of one PyBullet client (none when ``rest_steps`` is 0)."""

    def __init__(self, client: int, uids: Iterable[int], rest_steps: int) -> None:
        self.client = client
        self.rest_steps = int(rest_steps)
        self.uids = sorted(uids) if self.rest_steps > 0 else []
        self._rest = dict.fromkeys(self.uids, 0)
        self._awake: set[int] = set()  # bodies with sleeping disabled until they are left alone
        for uid in self.uids:
            p.changeDynamics(uid, -1, activationState=_ENABLE, sleepThreshold=REST_SPEED ** 2,
                             physicsClientId=client)

    @property
    def sleeping(self) -> list[int]:
        """Bodies sent to sleep and not moved since (Bullet may have woken some already)."""
        return [u for u in self.uids if self._rest[u] >= self.rest_steps]

    def update(self, robot_uid: int, held: Iterable[int]) -> None:
        """After each control step: count rest steps, keep bodies the robot touches or holds awake,
        send bodies that rested long enough to sleep."""
        if not self.uids:
            return
        cid = self.client
        near = set(held)  # held, touched by the robot, or resting on such a body (transitively)
        frontier = [robot_uid, *near]
        while frontier:
            u = frontier.pop()
            for c in p.getContactPoints(bodyA=u, physicsClientId=cid):
                other = c[2] if c[1] == u else c[1]
                if other in self._rest and other not in near:
                    near.add(other)
                    frontier.append(other)
        limit = REST_SPEED ** 2
        for uid in self.uids:
            if uid in near:
                self._rest[uid] = 0
                if uid not in self._awake:
                    self._awake.add(uid)
                    p.changeDynamics(uid, -1, activationState=_KEEP_AWAKE, physicsClientId=cid)
                continue
            if uid in self._awake:
                self._awake.discard(uid)
                p.changeDynamics(uid, -1, activationState=_ENABLE, physicsClientId=cid)
            (vx, vy, vz), (wx, wy, wz) = p.getBaseVelocity(uid, physicsClientId=cid)
            if vx * vx + vy * vy + vz * vz + wx * wx + wy * wy + wz * wz < limit:
                self._rest[uid] += 1
                if self._rest[uid] == self.rest_steps:
                    p.changeDynamics(uid, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=cid)
            else:
                self._rest[uid] = 0

    def bookkeeping(self) -> tuple[tuple[tuple[int, int], ...], frozenset[int]]:
        """This object's own state (rest counts, bodies kept awake), for :meth:`put_back`."""
        return tuple(self._rest.items()), frozenset(self._awake)

    def put_back(self, kept: tuple[tuple[tuple[int, int], ...], frozenset[int]]) -> None:
        """Return to :meth:`bookkeeping` ``kept``, taken when no physics step has run since: a body
        woken by hand in between that was not kept awake then may sleep again as before."""
        rest, awake = kept
        for uid in self._awake - awake:
            p.changeDynamics(uid, -1, activationState=_ENABLE, physicsClientId=self.client)
        self._rest, self._awake = dict(rest), set(awake)

    def wake(self, uid: int) -> None:
        """Body ``uid`` was moved by hand: wake it and restart its rest count."""
        if uid in self._rest:
            self._rest[uid] = 0
            self._awake.add(uid)
            p.changeDynamics(uid, -1, activationState=_KEEP_AWAKE, physicsClientId=self.client)
