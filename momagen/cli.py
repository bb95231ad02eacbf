"""What every command-line entry point shares: user errors as one paragraph, exit codes, logging."""

from __future__ import annotations

import logging
import sys
import textwrap
from collections.abc import Callable

from momagen.errors import MomagenError

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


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
