"""The two protocols every method is run under (Experiments 1–3).

- `RAW`, the paper's: the first n samples a method gives for a target are executed as they are.
- `PLANNER`, the live planner's (`gpn_hil.planning.planner.CandidatePlanner`): a pool of
  candidates is ordered by the forward model's landing distance to the target, and the first n
  that ruckig retimes and python-fcl finds collision-free with the known obstacles are executed.
"""

from __future__ import annotations

import numpy as np

RAW, PLANNER = "raw", "planner"
PROTOCOLS = (RAW, PLANNER)


def raw_choice(pool: int, throws: int, leading: tuple[int, ...] = ()) -> np.ndarray:
    """(*leading, pool) mask of the first `throws` candidates."""
    mask = np.zeros((*leading, pool), dtype=bool)
    mask[..., :throws] = True
    return mask


def planner_choice(predicted_error: np.ndarray, passes: np.ndarray, throws: int) -> np.ndarray:
    """Mask of the first `throws` passing candidates by predicted error.

    Args:
        predicted_error: (T, P) forward-model landing distance of each candidate to its target.
        passes: (T, P, ...) whether each candidate passes the planner's checks (trailing axes:
            e.g. one per obstacle map).
        throws: how many to choose per target.

    Returns:
        (T, P, ...) bool, True for chosen candidates; fewer than `throws` where too few pass.
    """
    error = np.where(np.isfinite(predicted_error), predicted_error, np.inf)
    order = np.argsort(error, axis=1, kind="stable")
    order = order.reshape(*order.shape, *([1] * (passes.ndim - 2)))
    ranked = np.take_along_axis(passes, np.broadcast_to(order, passes.shape), axis=1)
    chosen_ranked = ranked & (np.cumsum(ranked, axis=1) <= throws)
    chosen = np.zeros_like(chosen_ranked)
    np.put_along_axis(chosen, np.broadcast_to(order, passes.shape), chosen_ranked, axis=1)
    return chosen
