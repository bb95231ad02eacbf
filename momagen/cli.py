"""What every command-line entry point shares: user errors as one paragraph, exit codes, logging,
argument parsing whose mistakes are user errors, and interruptions that wait for a safe point."""

from __future__ import annotations

import argparse
import ctypes
import logging
import math
import signal
import sys
import textwrap
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NoReturn

from momagen.errors import MomagenError

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


class UsageError(MomagenError):
    """A command-line argument that argparse rejected (unknown flag, bad value, missing argument)."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose errors are :class:`UsageError` (one line and exit 2 through :func:`run`) rather
    than the usage text followed by the error."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def run(main: Callable[[], int | None]) -> None:
    """Run ``main``; a :class:`MomagenError` is printed as one paragraph (no traceback) and exits 2."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        code = main()
    except MomagenError as exc:
        print(textwrap.fill(f"error: {exc}", width=100), file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
    sys.exit(code or 0)


class Interrupts:
    """SIGINT and SIGTERM as :class:`KeyboardInterrupt`, but never inside :meth:`deferred` blocks.

    A signal that arrives while a block writes (a demo being appended, stats being replaced) is
    remembered and raised when the outermost block ends, so the files are left at a safe point. It
    is also never lost: Python drops an exception raised while it runs a finaliser or a weakref
    callback (h5py closes objects in those), so a signal stays *pending* until the caller, having
    caught the :class:`KeyboardInterrupt`, calls :meth:`acknowledge`; :meth:`check`, called between
    units of work, raises a pending one again."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: int | None = None
        self.pending = False
        self._depth = 0

    def install(self) -> Interrupts:
        for signum in self.SIGNALS:
            signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        self.received, self.pending = signum, True
        if self._depth == 0:
            self._raise()

    def _raise(self) -> NoReturn:
        raise KeyboardInterrupt(signal.Signals(self.received or signal.SIGINT).name)

    @contextmanager
    def deferred(self) -> Iterator[None]:
        """A block that a signal does not interrupt; it is raised at the end instead."""
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
        if self._depth == 0 and self.pending:
            self._raise()

    def check(self) -> None:
        """Raise :class:`KeyboardInterrupt` if a signal came and was not acknowledged (it was swallowed)."""
        if self.pending:
            self._raise()

    def acknowledge(self) -> None:
        """The caller has stopped because of the signal: it is no longer raised again."""
        self.pending = False


# ---------------------------------------------------------------- argument types (argparse ``type=``)
SEED_LIMIT = 2**32
"""Seeds and attempt indices lie in [0, 2**32): ``numpy.random.default_rng([seed, i])`` takes any
non-negative integer, but the seed is stored as an int64 HDF5 attribute and the attempt index in
four digits of file names and as a 32-bit word of the seed sequence."""


def int_in(low: int, high: int | None = None, what: str = "an integer") -> Callable[[str], int]:
    """An argparse type: an integer in [low, high) (no upper bound if ``high`` is None)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'") from None
        if value < low or (high is not None and value >= high):
            bound = f"at least {low}" if high is None else f"in [{low}, {high})"
            raise argparse.ArgumentTypeError(f"expected {what} {bound}, got {value}")
        return value

    return parse


count = int_in(1, what="a count")
"""A count: an integer >= 1 (demos, attempts, workers, strides)."""
index = int_in(0, SEED_LIMIT, what="a seed or attempt index")
"""A seed or an attempt index: an integer in [0, 2**32)."""


def non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got '{text}'") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


# ---------------------------------------------------------------- child processes
PR_SET_PDEATHSIG = 1  # prctl(2), Linux


def die_with_parent() -> None:
    """In a child process (``preexec_fn``, or first thing in a worker): receive SIGTERM when the
    parent dies, however it dies (a SIGKILLed run leaves no workers behind)."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
