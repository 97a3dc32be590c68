"""The paper's measures (IV.B, IV.C), on arrays of executed throws.

Accuracy and diversity live in `gpn_hil.throw.measures` (training uses them too); the
experiments read them from here.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from gpn_hil.throw.measures import diversity, harmonic_mean, rmse

__all__ = ["diversity", "harmonic_mean", "rmse", "successes_proportion"]


def successes_proportion(hits: np.ndarray, ks: Iterable[int]) -> np.ndarray:
    """SuccessesProportion(k, ·): the share of targets hit at least k times.

    Args:
        hits: (..., T, n) bool, whether throw j at target t hit.
        ks: the k values.

    Returns:
        (..., len(ks)) shares in [0, 1].
    """
    counts = np.asarray(hits, bool).sum(axis=-1)  # (..., T)
    return np.stack([(counts >= k).mean(axis=-1) for k in ks], axis=-1)
