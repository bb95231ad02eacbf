"""An output folder with one writer at a time: created when a run starts writing, locked while it does.

The lock is ``fcntl.flock`` on ``DIR/.lock`` (which holds the writer's pid), so it is released by
the kernel however the writer ends, ``kill -9`` included, and a second writer gets a clear error
instead of writing beside the first. Nothing is created until :func:`claim` is called, which the
commands do only after every argument and input file has been checked.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

from momagen.errors import MomagenError

LOCK_NAME = ".lock"


def check_target(out: Path) -> None:
    """Refuse an ``--out`` that can never be a folder (a file there or above), before anything is made."""
    if out.exists() and not out.is_dir():
        raise MomagenError(f"--out {out} is a file, not a folder; choose a folder for the outputs")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise MomagenError(f"--out {out}: {parent} is a file, not a folder")
            break


def claim(out: Path, command: str, resume: bool = False) -> IO[str]:
    """Create ``out`` if needed and lock it for this process; the returned handle holds the lock
    until it is closed (or the process ends). Without ``resume`` the folder must be empty."""
    check_target(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        handle = (out / LOCK_NAME).open("a+")
    except OSError as exc:
        raise MomagenError(f"cannot create the output folder {out}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "?"
        handle.close()
        raise MomagenError(f"another {command} (pid {holder}) is writing into {out}; wait for it to finish, "
                           f"stop it, or choose another --out") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    others = [p.name for p in out.iterdir() if p.name != LOCK_NAME]
    if others and not resume:
        handle.close()
        raise MomagenError(f"output folder {out} already exists and is not empty; choose another --out, remove it, "
                           f"or continue the run in it with --resume")
    return handle
