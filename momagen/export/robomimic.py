"""robomimic-complete datasets: ``next_obs``, ``dones``, ``rewards`` and the ``mask/train`` /
``mask/valid`` filter keys, added to a copy of a dataset (the input is never modified).

Conventions, per demo of T steps:

- ``next_obs/<key>`` row t is ``obs/<key>`` row t+1 for t < T-1. The last row is the observation
  after the last action, as robomimic's ``dataset_states_to_obs.py`` gets it by playing that action:
  here ``final/obs/<key>``, which :mod:`momagen.io.demos` records for every low-dim key. A key without
  a ``final/obs`` row (camera keys added by a renderer that did not write one) repeats its last row;
  each ``next_obs`` dataset says which in its ``last_row`` attribute (``"final"`` or ``"repeated"``).
- ``dones`` and ``rewards``: as :func:`momagen.io.demos.write_demo` writes them into every demo: done 1
  at the last step, 0 elsewhere (robomimic's ``done_mode`` 1); reward sparse, 1 at the last step of
  a successful demo, 0 everywhere else (the generator stops a demo soon after success, so the last
  step is where success holds). The export checks they are there.
- ``mask/train`` and ``mask/valid``: byte strings of demo names (robomimic's filter keys), a seeded
  split with ``floor(valid_fraction * n)`` validation demos (robomimic's ``split_train_val.py``
  rounding) and at least one training demo. Other filter keys under ``mask/`` are kept.

Every other group and attribute is copied byte for byte (the output starts as a copy of the file).
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from momagen.errors import MomagenError, SpecError
from momagen.export.dataset import dones_rewards, num_steps, open_dataset
from momagen.io.demos import LIBVER
from momagen.io.staging import require_new, staged

log = logging.getLogger(__name__)

ROWS_PER_COPY = 256  # next_obs is copied in blocks of rows so that image keys never sit in memory whole


@dataclass(frozen=True)
class RobomimicSummary:
    """What :func:`complete_for_robomimic` wrote."""

    path: Path
    train: tuple[str, ...]
    valid: tuple[str, ...]
    next_obs_keys: tuple[str, ...]
    repeated_last: tuple[str, ...]  # keys whose last next_obs row repeats the last obs (no final/obs)

    def line(self) -> str:
        note = f"; last row repeated for {', '.join(self.repeated_last)}" if self.repeated_last else ""
        return (f"wrote {self.path}: {len(self.train) + len(self.valid)} demos ({len(self.train)} train, "
                f"{len(self.valid)} valid), next_obs for {len(self.next_obs_keys)} keys{note}")


def split_demos(names: Sequence[str], valid_fraction: float = 0.1, seed: int = 0) -> tuple[list[str], list[str]]:
    """Seeded train/valid split of demo names: ``floor(valid_fraction * n)`` demos (at most n - 1) go to
    valid. The same names, fraction and seed always give the same split; both lists keep index order."""
    if not 0.0 <= valid_fraction < 1.0:
        raise MomagenError(f"--valid-fraction must be in [0, 1), got {valid_fraction}")
    n = len(names)
    n_valid = min(int(np.floor(valid_fraction * n + 1e-9)), max(n - 1, 0))
    chosen = set(np.random.default_rng(seed).permutation(n)[:n_valid].tolist())
    train = [name for i, name in enumerate(names) if i not in chosen]
    valid = [name for i, name in enumerate(names) if i in chosen]
    return train, valid


def complete_for_robomimic(src: str | Path, dst: str | Path, valid_fraction: float = 0.1,
                           split_seed: int = 0) -> RobomimicSummary:
    """Write a copy of dataset ``src`` at ``dst`` (which must not exist) with ``next_obs`` and
    ``mask/{train,valid}`` (see the module docstring for the conventions)."""
    src, dst = Path(src), require_new(dst)
    f, names = open_dataset(src)
    f.close()
    train, valid = split_demos(names, valid_fraction, split_seed)
    keys: set[str] = set()
    repeated: set[str] = set()
    with staged(dst) as tmp:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "a", libver=LIBVER) as out:
            for name in names:
                group = out["data"][name]
                where = f"data/{name}"
                T = num_steps(group)
                if "obs" not in group:
                    raise SpecError(src, f"{where}/obs", "is missing: not a momagen demo file")
                done_keys, last_repeated = _write_next_obs(group, T, src, where)
                keys |= set(done_keys)
                repeated |= set(last_repeated)
                dones_rewards(group, T)  # robomimic reads them: present, one per step
            mask = out.require_group("mask")
            for key, members in (("train", train), ("valid", valid)):
                if key in mask:
                    log.info("replacing the existing mask/%s of %s", key, src)
                    del mask[key]
                mask.create_dataset(key, data=np.array(members, dtype="S"))
            mask.attrs["valid_fraction"] = float(valid_fraction)
            mask.attrs["split_seed"] = int(split_seed)
    return RobomimicSummary(dst, tuple(train), tuple(valid), tuple(sorted(keys)), tuple(sorted(repeated)))


def _write_next_obs(group: h5py.Group, T: int, src: Path, where: str) -> tuple[list[str], list[str]]:
    """``next_obs/<key>`` for every ``obs/<key>`` of one demo; returns the keys and those whose last row
    was repeated. Chunking and compression follow the obs dataset's."""
    if "next_obs" in group:
        log.info("%s:%s already has next_obs; it is rewritten from obs", src, where)
        del group["next_obs"]
    obs, nxt = group["obs"], group.create_group("next_obs")
    final = group.get("final/obs")
    keys, repeated = [], []
    for key, ds in obs.items():
        if not isinstance(ds, h5py.Dataset):
            continue
        if ds.shape[0] != T:
            raise SpecError(src, f"{where}/obs/{key}", f"has {ds.shape[0]} rows but the demo has {T} steps")
        out = nxt.create_dataset(key, shape=ds.shape, dtype=ds.dtype, chunks=ds.chunks, compression=ds.compression,
                                 compression_opts=ds.compression_opts, shuffle=ds.shuffle)
        for start in range(1, T, ROWS_PER_COPY):
            stop = min(start + ROWS_PER_COPY, T)
            out[start - 1:stop - 1] = ds[start:stop]
        last = final.get(key) if final is not None else None
        if isinstance(last, h5py.Dataset) and last.shape == (1, *ds.shape[1:]):
            out[T - 1] = last[0]
            out.attrs["last_row"] = "final"
        else:
            out[T - 1] = ds[T - 1]
            out.attrs["last_row"] = "repeated"
            repeated.append(key)
        keys.append(key)
    return keys, repeated
