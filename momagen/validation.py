"""Ranges of the command-line arguments and generation settings, checked before anything runs.

Argument checks are argparse ``type=`` functions, so a bad value is reported by the parser as
``argument --seed: ...`` (one line, exit 2 through :class:`momagen.cli.ArgumentParser`).
:func:`check_generation_config` checks the values of a :class:`~momagen.tamp.config.GenerationConfig`
that its loader accepts by type only (a budget of 0 candidates is an int, but the search cannot
run with it), naming the config file and the field.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from momagen.errors import SpecError
from momagen.tamp.config import GenerationConfig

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


# Per setting: (lowest, highest, whether the lowest itself is allowed). Every setting not listed is
# only type-checked by load_config (booleans, strings) or is a non-negative number (load_config).
CONFIG_RANGES: dict[str, tuple[float, float | None, bool]] = {
    "max_nodes_per_attempt": (1, None, True),
    "max_seconds_per_attempt": (0.0, None, False),
    "base_candidates": (1, None, True),
    "base_ik_top_k": (1, None, True),
    "torso_candidates": (1, None, True),
    "arm_ik_candidates": (1, None, True),
    "contact_subsample": (0, None, True),
    "visibility_threshold": (0.0, 1.0, True),
    "plans_per_phase": (1, None, True),
    "visibility_points": (1, None, True),
    "base_plan_checks": (1, None, True),
    "arm_plan_checks": (1, None, True),
    "drive_speed": (0.0, 1.0, False),
    "arm_speed": (0.0, 1.0, False),
    "interpolation_step_m": (0.0, None, False),
    "interpolation_step_rad": (0.0, None, False),
    "route_cell_m": (0.0, None, False),
    "route_hidden_weight": (0.0, None, True),
    "nav_visibility_every": (1, None, True),
    "contact_erp": (0.0, 1.0, False),
    "solver_iterations": (1, None, True),
}


def check_generation_config(config: GenerationConfig, file: str | Path | None) -> GenerationConfig:
    """``config`` if every budget, stride and fraction is in its range, else a :class:`SpecError`
    naming ``file`` (or ``config`` for the defaults), the field and the range."""
    for name, (low, high, low_ok) in CONFIG_RANGES.items():
        value = getattr(config, name)
        above = value >= low if low_ok else value > low
        if not above or (high is not None and value > high):
            lower = f"at least {low}" if low_ok else f"greater than {low}"
            expected = lower if high is None else f"{lower} and at most {high}"
            raise SpecError(file if file is not None else "config", name, f"must be {expected}, got {value!r}")
    return config
