"""Where a generation run's attempts run: this process, local worker processes, or a Ray cluster.

Attempts are the unit of work (:mod:`momagen.executors.attempt`); every executor yields their
outcomes in attempt order, so ``momagen.search`` writes the same dataset whatever ``--executor``
and ``--workers`` are.
"""

from momagen.executors.attempt import WORKER_LOST, AttemptOutcome, AttemptRunner, RunSpec
from momagen.executors.local import InProcessExecutor, ProcessPoolAttempts

__all__ = ["WORKER_LOST", "AttemptOutcome", "AttemptRunner", "InProcessExecutor", "ProcessPoolAttempts", "RunSpec"]
