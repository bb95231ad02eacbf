"""Attempts run in this process (one worker) or in local worker processes (several).

Both yield outcomes in attempt order (see :mod:`momagen.executors.attempt`), so the writer sees the
same sequence whatever the number of workers. With several workers at most ``2 x workers``
attempts are in flight; attempts past the one that completes the run are computed and discarded.
A worker that dies (killed, crashed) breaks the process pool: a new pool is started and every
attempt that was in flight is run once more; an attempt whose second run also loses its worker is
recorded as :data:`~momagen.executors.attempt.WORKER_LOST`. Workers die with this process
(``PR_SET_PDEATHSIG``) and ignore SIGINT (Ctrl-C reaches the whole process group: the writer
stops them).
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from momagen.executors.attempt import AttemptOutcome, AttemptRunner, RunSpec, lost_outcome

_RUNNER: AttemptRunner | None = None  # the worker process's runner (one per process, built once)


def _init_worker(spec: RunSpec) -> None:
    from momagen.cli import die_with_parent

    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    global _RUNNER
    _RUNNER = AttemptRunner.from_spec(spec)


def _run(i: int) -> AttemptOutcome:
    assert _RUNNER is not None, "worker not initialised"
    return _RUNNER.run(i)


class InProcessExecutor:
    """Runs each attempt when the writer asks for it, in the writer's own process and backend."""

    def __init__(self, runner: AttemptRunner) -> None:
        self.runner = runner

    def outcomes(self, indices: Iterable[int]) -> Iterator[AttemptOutcome]:
        for i in indices:
            yield self.runner.run(i)

    def close(self) -> None:
        self.runner.close()


class ProcessPoolAttempts:
    """Runs attempts on ``workers`` local processes, each with its own backend."""

    def __init__(self, spec: RunSpec, workers: int) -> None:
        self.spec, self.workers = spec, workers
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("forkserver"),
                                         initializer=_init_worker, initargs=(self.spec,))
        return self._pool

    def outcomes(self, indices: Iterable[int]) -> Iterator[AttemptOutcome]:
        todo = iter(indices)
        pool = self._pool or self._new_pool()  # kept across calls: its workers stay loaded
        flight: dict[int, Future] = {}
        tries: dict[int, int] = {}
        order: list[int] = []

        def submit(i: int) -> None:
            tries[i] = tries.get(i, 0) + 1
            flight[i] = pool.submit(_run, i)

        while True:
            while len(flight) < 2 * self.workers:
                i = next(todo, None)
                if i is None:
                    break
                order.append(i)
                submit(i)
            if not order:
                return
            i = order[0]
            try:
                outcome = flight[i].result()
            except BrokenProcessPool:
                pool = self._new_pool()
                lost = [j for j in order if tries[j] >= 2]
                for j in order:
                    if j not in lost:
                        submit(j)
                for j in lost:
                    flight[j] = _done(lost_outcome(j, "its worker process died twice while running it"))
                continue
            del flight[i]
            order.pop(0)
            yield outcome

    def close(self) -> None:
        if self._pool is not None:
            for proc in list(getattr(self._pool, "_processes", {}).values()):
                proc.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _done(outcome: AttemptOutcome) -> Future:
    future: Future = Future()
    future.set_result(outcome)
    return future
