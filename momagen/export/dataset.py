"""What every export shares: opening a dataset with its demos checked, the kinds of per-step keys, and
outputs that are never overwritten and appear only once complete.

An export reads ``data/demo_<i>`` groups of a :mod:`momagen.io.demos` file directly with h5py, so that
keys added after recording (camera images, depth, segmentation, point clouds) are handled generically
by their shape and dtype rather than by name.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from momagen.errors import MomagenError
from momagen.io.demos import list_demos

log = logging.getLogger(__name__)


def open_dataset(path: str | Path) -> tuple[h5py.File, list[str]]:
    """``path`` opened read-only and its demo names in index order.

    A missing or unreadable file, or one without ``data/``, is a :class:`~momagen.errors.SpecError`
    (from :func:`momagen.io.demos.list_demos`); a file without demos is a :class:`MomagenError`."""
    path = Path(path)
    names = list_demos(path)
    if not names:
        raise MomagenError(f"{path}: the dataset has no demos (no data/demo_<i> group); nothing to export")
    return h5py.File(path, "r"), names


def require_new(path: str | Path) -> Path:
    """``path`` if nothing exists there yet; exports never overwrite."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise MomagenError(f"{path} already exists; exports never overwrite, choose a new --out")
    return path


@contextmanager
def staged(path: Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` to write into, renamed to ``path`` when the block succeeds and
    removed when it fails, so that a reader never sees half an export."""
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    _remove(tmp)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        yield tmp
        require_new(path)  # again: something may have appeared there while we wrote
        os.rename(tmp, path)
    finally:
        _remove(tmp)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def is_image(ds: h5py.Dataset) -> bool:
    """A camera image key: uint8, T x H x W x 3."""
    return ds.dtype == np.uint8 and ds.ndim == 4 and ds.shape[-1] == 3


def num_steps(group: h5py.Group) -> int:
    """T of a demo group: its ``num_samples`` attribute, else the rows of ``actions``."""
    if "num_samples" in group.attrs:
        return int(group.attrs["num_samples"])
    return int(group["actions"].shape[0])


def dones_rewards(group: h5py.Group, T: int) -> tuple[np.ndarray, np.ndarray]:
    """The demo's ``dones`` and ``rewards`` (T,), or, where missing, the convention of
    :func:`momagen.io.demos.write_demo`: done 1 at the last step, reward 1 at the last step of a
    successful demo (``success`` attribute 1), 0 elsewhere."""
    dones = np.zeros(T)
    dones[-1] = 1.0
    if "dones" in group and group["dones"].shape == (T,):
        dones = np.asarray(group["dones"][()], float)
    rewards = np.zeros(T)
    rewards[-1] = float(int(group.attrs.get("success", -1)) == 1)
    if "rewards" in group and group["rewards"].shape == (T,):
        rewards = np.asarray(group["rewards"][()], float)
    return dones, rewards
