"""Feature statistics in lerobot's ``stats.json`` form: min, max, mean, std, count and the quantiles
q01, q10, q50, q90, q99, per episode and merged over episodes.

Shapes follow lerobot: a vector feature (D,) has (D,) statistics and a scalar one (1,); an image has
per-channel statistics of shape (3, 1, 1) on values scaled to [0, 1]. A feature with a per-frame shape of
two or more axes (a point cloud N x 3) gets statistics per last axis (3,), which broadcast against
every point: per-point statistics would mean nothing, as a point's index is arbitrary.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
MAX_IMAGE_SAMPLES = 100  # frames per episode, as lerobot samples them


def image_sample_rows(T: int) -> np.ndarray:
    """Evenly spaced frame indices for an episode's image statistics (all frames if T <= 100)."""
    return np.unique(np.round(np.linspace(0, T - 1, min(T, MAX_IMAGE_SAMPLES))).astype(int))


def feature_stats(values: np.ndarray, image: bool = False) -> dict[str, np.ndarray]:
    """Statistics of one episode's feature: ``values`` (N, *shape); images (N, H, W, 3) uint8."""
    values = np.asarray(values)
    count = np.array([values.shape[0]])
    if image:
        flat = values.reshape(-1, values.shape[-1]).astype(np.float32) / 255.0
        out_shape: tuple[int, ...] = (values.shape[-1], 1, 1)
    elif values.ndim <= 2:
        flat = values.reshape(values.shape[0], -1).astype(np.float64)
        out_shape = (flat.shape[1],)
    else:
        flat = values.reshape(-1, values.shape[-1]).astype(np.float64)
        out_shape = (values.shape[-1],)
    stats = {"min": flat.min(axis=0), "max": flat.max(axis=0), "mean": flat.mean(axis=0), "std": flat.std(axis=0)}
    for key, q in zip(QUANTILE_KEYS, np.quantile(flat, QUANTILES, axis=0), strict=True):
        stats[key] = q
    out = {k: np.asarray(v, np.float64).reshape(out_shape) for k, v in stats.items()}
    out["count"] = count
    return out


def merge_stats(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Statistics over several episodes from theirs: exact min, max, mean and std (pooled variance);
    quantiles as the count-weighted mean of the episodes' (lerobot's approximation)."""
    counts = np.array([float(p["count"][0]) for p in parts])
    w = (counts / counts.sum()).reshape(-1, *([1] * np.ndim(parts[0]["mean"])))
    means = np.stack([p["mean"] for p in parts])
    mean = (w * means).sum(axis=0)
    second = (w * (np.stack([p["std"] for p in parts]) ** 2 + means ** 2)).sum(axis=0)
    out = {"min": np.min([p["min"] for p in parts], axis=0), "max": np.max([p["max"] for p in parts], axis=0),
           "mean": mean, "std": np.sqrt(np.maximum(second - mean ** 2, 0.0)),
           "count": np.array([int(counts.sum())])}
    for key in QUANTILE_KEYS:
        out[key] = (w * np.stack([p[key] for p in parts])).sum(axis=0)
    return out


def to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, list]]:
    return {feature: {k: np.asarray(v).tolist() for k, v in s.items()} for feature, s in stats.items()}
