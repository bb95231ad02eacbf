"""What every export shares: opening a dataset with its demos checked and the kinds of per-step keys
(outputs are staged by :mod:`momagen.io.staging`).

An export reads ``data/demo_<i>`` groups of a :mod:`momagen.io.demos` file directly with h5py, so that
keys added after recording (camera images, depth, segmentation, point clouds) are handled generically
by their shape and dtype rather than by name.
"""

from __future__ import annotations

import logging
from pathlib import Path

import h5py
import numpy as np

from momagen.errors import MomagenError, SpecError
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


def is_image(ds: h5py.Dataset) -> bool:
    """A camera image key: uint8, T x H x W x 3."""
    return ds.dtype == np.uint8 and ds.ndim == 4 and ds.shape[-1] == 3


def num_steps(group: h5py.Group) -> int:
    """T of a demo group: its ``num_samples`` attribute, else the rows of ``actions``."""
    if "num_samples" in group.attrs:
        return int(group.attrs["num_samples"])
    return int(group["actions"].shape[0])


def dones_rewards(group: h5py.Group, T: int) -> tuple[np.ndarray, np.ndarray]:
    """The demo's ``dones`` and ``rewards`` (T,) as :func:`momagen.io.demos.write_demo` wrote them; a
    group without them is a :class:`SpecError`."""
    out = []
    for key in ("dones", "rewards"):
        if key not in group or group[key].shape != (T,):
            raise SpecError(group.file.filename, f"{group.name.lstrip('/')}/{key}",
                            f"must be {T} values (one per step), as momagen writes them")
        out.append(np.asarray(group[key][()], float))
    return out[0], out[1]
