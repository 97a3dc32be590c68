"""Multi-view triangulation of one marker with a residual gate, as Motive reconstructs markers.

Each camera that sees the marker contributes a ray (its optical centre and the undistorted
direction through the blob centroid). The marker is the least-squares point nearest all rays; its
residual is the mean distance from that point to the rays (Motive's "residual"). Rays farther
than the gate are dropped, worst first, while at least `min_rays` remain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reconstruction:
    """A triangulated marker.

    Attributes:
        position: (3,) m.
        residual: mean ray distance, m.
        rays: how many rays were used.
    """

    position: np.ndarray
    residual: float
    rays: int


def nearest_point(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(3,) the point minimising the summed squared distance to (K, 3) rays (unit directions)."""
    projectors = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    return np.linalg.solve(projectors.sum(axis=0), np.einsum("kij,kj->i", projectors, origins))


def ray_distances(point: np.ndarray, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(K,) distances from `point` to each ray."""
    offsets = point - origins
    along = np.einsum("kj,kj->k", offsets, directions)
    return np.linalg.norm(offsets - along[:, None] * directions, axis=1)


def triangulate(
    origins: np.ndarray, directions: np.ndarray, gate_m: float = 0.01, min_rays: int = 2
) -> Reconstruction | None:
    """The marker seen along (K, 3) rays, or None if fewer than `min_rays` agree within the gate.

    Args:
        origins: (K, 3) camera centres, m.
        directions: (K, 3) unit ray directions.
        gate_m: a ray farther than this from the solution is dropped (worst first).
        min_rays: the fewest rays a marker may be reconstructed from.
    """
    keep = np.arange(len(origins))
    while len(keep) >= min_rays:
        try:
            point = nearest_point(origins[keep], directions[keep])
        except np.linalg.LinAlgError:  # parallel rays: no unique nearest point
            return None
        distances = ray_distances(point, origins[keep], directions[keep])
        worst = int(np.argmax(distances))
        if distances[worst] <= gate_m:
            return Reconstruction(point, float(distances.mean()), len(keep))
        keep = np.delete(keep, worst)
    return None
