"""Attempts on a Ray cluster: one actor per worker, each holding its own backend.

``address`` is ``None`` (a private Ray instance on this machine with ``workers`` CPUs), ``auto``
(the cluster this machine belongs to, started with ``ray start``) or ``HOST:PORT`` of a head node.
Every worker needs this checkout and its Python environment at the same path (the actors load the
task and source demo by the paths the run records). Outcomes come back in attempt order like the
local executor's. An actor that dies (its process killed, its node lost) costs the attempts it
held: each is run once more on a new actor, and one that loses its worker again is recorded as
:data:`~momagen.executors.attempt.WORKER_LOST`. The actors are killed when the run ends or is
interrupted. A private instance starts its workers at niceness 0 (Ray's default is 15); on a
cluster, start the nodes with ``RAY_worker_niceness=0 ray start ...`` for the same.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from typing import Any

from momagen.errors import MomagenError
from momagen.executors.attempt import AttemptOutcome, AttemptRunner, RunSpec, lost_outcome


class _Worker:
    """The actor: a runner built once, then one attempt per call."""

    def __init__(self, spec: RunSpec) -> None:
        self.runner = AttemptRunner.from_spec(spec)

    def pid(self) -> int:
        return os.getpid()

    def run(self, i: int) -> AttemptOutcome:
        return self.runner.run(i)


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise MomagenError("--executor ray needs the ray package: pip install 'ray==2.61.0' "
                           "(or pip install -e '.[ray]')") from None
    return ray


class RayAttempts:
    """Runs attempts on ``workers`` Ray actors."""

    def __init__(self, spec: RunSpec, workers: int, address: str | None = None) -> None:
        ray = _ray()
        self.ray, self.spec, self.workers = ray, spec, workers
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            try:
                if address is None:
                    # Ray starts workers at niceness 15 by default, so that they yield to the driver; here
                    # the workers are the work, and on a busy machine a niced worker is starved.
                    os.environ.setdefault("RAY_worker_niceness", "0")
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
                else:
                    ray.init(address=address, include_dashboard=False, log_to_driver=False)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise MomagenError(f"cannot connect to the Ray cluster at --ray-address {address}: {exc}") from None
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < workers:  # the actors beyond the cluster's CPUs would wait for one forever
            self.close()
            raise MomagenError(f"the Ray cluster at {address or 'this machine'} has {cpus} CPUs, fewer than "
                               f"--workers {workers} (one CPU per worker)")
        self._actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_Worker)
        self.actors = [self._actor_cls.remote(spec) for _ in range(workers)]

    def outcomes(self, indices: Iterable[int]) -> Iterator[AttemptOutcome]:
        ray = self.ray
        todo = iter(indices)
        idle = list(range(len(self.actors)))
        flight: dict[Any, tuple[int, int]] = {}  # object ref -> (attempt, actor slot)
        tries: dict[int, int] = {}
        ready: dict[int, AttemptOutcome] = {}
        retry: list[int] = []
        order: list[int] = []
        while True:
            while idle and (retry or len(order) < 2 * self.workers):
                if retry:
                    i = retry.pop(0)
                else:
                    i = next(todo, None)
                    if i is None:
                        break
                    order.append(i)
                slot = idle.pop()
                tries[i] = tries.get(i, 0) + 1
                flight[self.actors[slot].run.remote(i)] = (i, slot)
            while order and order[0] in ready:
                yield ready.pop(order.pop(0))
            if not order:
                return
            done, _ = ray.wait(list(flight), num_returns=1)
            ref = done[0]
            i, slot = flight.pop(ref)
            try:
                ready[i] = ray.get(ref)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError) as exc:
                self.actors[slot] = self._actor_cls.remote(self.spec)
                if tries[i] >= 2:
                    ready[i] = lost_outcome(i, f"its Ray worker died twice while running it ({type(exc).__name__})")
                else:
                    retry.append(i)
            idle.append(slot)

    def worker_pids(self) -> list[int]:
        return self.ray.get([a.pid.remote() for a in self.actors])

    def close(self) -> None:
        for actor in getattr(self, "actors", []):
            self.ray.kill(actor)
        self.actors = []
        if self._owns_ray and self.ray.is_initialized():
            self.ray.shutdown()
