"""The MoMaGen paper's generation results (ICLR 2026, Tables 2 and 3), for printing beside ours.

Values per (level, method), in task order :data:`TASKS`; method names are this package's
(``momagen_no_vis`` is the paper's "w/o vis. const."). The paper reports the baselines at D1 and
D2 as zero success ("omitted for D1/D2 because the objects are beyond the reachability of replayed
base poses") with no visibility; it has no plain MimicGen row. ``None``: the paper has no number.
"""

from __future__ import annotations

TASKS = ("pick_cup", "tidy_table", "put_dishes_away", "clean_frying_pan")

_BASELINES_ZERO = (0.0, 0.0, 0.0, 0.0)

SUCCESS: dict[tuple[str, str], tuple[float, ...]] = {  # Table 2: generation success rate
    ("D0", "momagen"): (0.86, 0.80, 0.38, 0.51),
    ("D0", "skillmimicgen"): (1.00, 0.69, 0.38, 0.40),
    ("D0", "dexmimicgen"): (1.00, 0.72, 0.38, 0.35),
    ("D0", "momagen_no_soft_vis"): (0.88, 0.78, 0.50, 0.46),
    ("D0", "momagen_no_hard_vis"): (0.97, 0.59, 0.29, 0.24),
    ("D0", "momagen_no_vis"): (0.97, 0.74, 0.29, 0.36),
    ("D1", "momagen"): (0.60, 0.64, 0.34, 0.20),
    ("D1", "momagen_no_vis"): (0.66, 0.48, 0.23, 0.13),
    ("D1", "skillmimicgen"): _BASELINES_ZERO,
    ("D1", "dexmimicgen"): _BASELINES_ZERO,
    ("D2", "momagen"): (0.47, 0.22, 0.07, 0.16),
    ("D2", "momagen_no_vis"): (0.50, 0.16, 0.05, 0.12),
    ("D2", "skillmimicgen"): _BASELINES_ZERO,
    ("D2", "dexmimicgen"): _BASELINES_ZERO,
}

VISIBILITY: dict[tuple[str, str], tuple[float, ...]] = {  # Table 3: target visibility during navigation
    ("D0", "momagen"): (1.00, 0.86, 0.79, 0.69),
    ("D0", "skillmimicgen"): (1.00, 0.40, 0.71, 0.65),
    ("D0", "dexmimicgen"): (1.00, 0.39, 0.71, 0.67),
    ("D0", "momagen_no_soft_vis"): (1.00, 0.63, 0.62, 0.56),
    ("D0", "momagen_no_hard_vis"): (0.98, 0.63, 0.68, 0.55),
    ("D0", "momagen_no_vis"): (0.90, 0.46, 0.40, 0.35),
    ("D1", "momagen"): (0.93, 0.89, 0.78, 0.80),
    ("D1", "momagen_no_vis"): (0.71, 0.46, 0.40, 0.43),
    ("D2", "momagen"): (0.94, 0.79, 0.75, 0.81),
    ("D2", "momagen_no_vis"): (0.73, 0.48, 0.40, 0.44),
}


def paper_value(table: dict[tuple[str, str], tuple[float, ...]], task: str, level: str, method: str) -> float | None:
    """The paper's number for a cell of ``table`` (:data:`SUCCESS` or :data:`VISIBILITY`), or None."""
    row = table.get((level, method))
    return row[TASKS.index(task)] if row is not None and task in TASKS else None
