"""Outputs that are never overwritten and appear only once complete: a file or folder is written
under a temporary sibling name and put in place at the end (one mechanism for ``render_obs`` and the
exports)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from momagen.errors import MomagenError


def require_new(path: str | Path) -> Path:
    """``path`` if nothing exists there yet, else a :class:`MomagenError` (outputs never overwrite)."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise MomagenError(f"{path} already exists; outputs are never overwritten: choose a new --out")
    return path


@contextmanager
def staged(path: str | Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` to write a file or folder into, put at ``path`` when the block
    succeeds and removed when it fails, so that a reader never sees half an output. A file is
    hard-linked into place (unlike a rename, that fails rather than replace one made meanwhile)."""
    path = require_new(path)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    _remove(tmp)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        yield tmp
        try:
            if tmp.is_dir():
                require_new(path)  # again: something may have appeared there while we wrote
                os.rename(tmp, path)
            else:
                os.link(tmp, path)
        except FileExistsError:
            raise MomagenError(f"{path} appeared while it was written; outputs are never overwritten") from None
    finally:
        _remove(tmp)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
