"""Measures of executed or predicted throws (the paper's IV.B): accuracy and diversity, in m."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def rmse(errors: np.ndarray) -> float:
    """Root-mean-square of finite landing errors, m (NaN if none landed)."""
    errors = np.asarray(errors, float)
    errors = errors[np.isfinite(errors)]
    return float(np.sqrt(np.mean(errors**2))) if len(errors) else float("nan")


def diversity(waypoints: np.ndarray) -> float:
    """The paper's diversity of (n, W, 3) ball flights to one target, m.

    At each of the W waypoints (equally spaced in time along each flight), the standard
    deviation across the n throws (root of the summed per-axis variances); averaged over the
    waypoints. Flights with NaN (no flight) are left out; fewer than two flights give 0.
    """
    waypoints = np.asarray(waypoints, float)
    waypoints = waypoints[np.isfinite(waypoints).all(axis=(1, 2))]
    if len(waypoints) < 2:
        return 0.0
    return float(np.sqrt(waypoints.var(axis=0).sum(axis=-1)).mean())


def harmonic_mean(rmse_m: npt.ArrayLike, diversity_m: npt.ArrayLike) -> np.ndarray:
    """Harmonic mean of accuracy (1 − RMSE, floored at 0) and diversity, elementwise.

    A target no throw landed at (RMSE NaN) scores 0.
    """
    accuracy = np.clip(1.0 - np.nan_to_num(np.asarray(rmse_m, float), nan=1.0), 0.0, None)
    diversity_m = np.asarray(diversity_m, float)
    total = accuracy + diversity_m
    return np.where(total > 0, 2 * accuracy * diversity_m / np.maximum(total, 1e-12), 0.0)
