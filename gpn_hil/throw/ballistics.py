"""Ball flight from release to the floor: closed-form without drag, RK4 with quadratic drag.

The ball lands when its centre is one radius above the floor (it touches z = 0); the landing
point is the centre's (x, y) at that instant.
"""

from __future__ import annotations

import numpy as np


def _drag_flight(
    p0: np.ndarray, v0: np.ndarray, floor_z: float, gravity: float, drag: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    n = p0.shape[0]
    g = np.array([0.0, 0.0, -gravity])

    def accel(v: np.ndarray) -> np.ndarray:
        return g - drag * np.linalg.norm(v, axis=1, keepdims=True) * v

    p, v = p0.copy(), v0.copy()
    t = np.zeros(n)
    landing = np.full((n, 2), np.nan)
    flight = np.full(n, np.nan)
    active = p[:, 2] > floor_z
    landing[~active] = p[~active, :2]
    flight[~active] = 0.0
    for _ in range(int(60.0 / dt)):
        if not active.any():
            break
        pa, va = p[active], v[active]
        k1v, k1p = accel(va), va
        k2v, k2p = accel(va + 0.5 * dt * k1v), va + 0.5 * dt * k1v
        k3v, k3p = accel(va + 0.5 * dt * k2v), va + 0.5 * dt * k2v
        k4v, k4p = accel(va + dt * k3v), va + dt * k3v
        new_p = pa + dt / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        new_v = va + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        crossed = new_p[:, 2] <= floor_z
        idx = np.flatnonzero(active)
        if crossed.any():
            # Linear interpolation inside the last step: error O(dt²·g), sub-millimetre at 1 ms.
            frac = (pa[crossed, 2] - floor_z) / (pa[crossed, 2] - new_p[crossed, 2])
            hit = idx[crossed]
            landing[hit] = pa[crossed, :2] + frac[:, None] * (new_p[crossed, :2] - pa[crossed, :2])
            flight[hit] = t[hit] + frac * dt
        p[idx], v[idx] = new_p, new_v
        t[idx] += dt
        active[idx[crossed]] = False
    return landing, flight


def flight_to_floor(
    release_position: np.ndarray,
    release_velocity: np.ndarray,
    ball_radius: float,
    gravity: float = 9.81,
    drag: float = 0.0,
    dt: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Where and when balls released at given states touch the floor.

    Args:
        release_position: (N, 3) ball centre at release, m.
        release_velocity: (N, 3) m/s.
        ball_radius: m; the centre stops at z = radius.
        gravity: m/s², acting along −z.
        drag: k of the quadratic drag deceleration −k|v|v (1/m); 0 for vacuum (closed form).
        dt: RK4 step used only with drag, s.

    Returns:
        landing (N, 2) centre (x, y) at touchdown, m; flight_time (N,) s. A ball released at or
        below the touchdown height lands where it is, at t = 0.
    """
    p0 = np.atleast_2d(np.asarray(release_position, float))
    v0 = np.atleast_2d(np.asarray(release_velocity, float))
    if drag > 0.0:
        return _drag_flight(p0, v0, ball_radius, gravity, drag, dt)
    height = np.maximum(p0[:, 2] - ball_radius, 0.0)
    vz = v0[:, 2]
    flight = (vz + np.sqrt(vz**2 + 2.0 * gravity * height)) / gravity
    flight = np.where(height > 0.0, flight, 0.0)
    landing = p0[:, :2] + v0[:, :2] * flight[:, None]
    return landing, flight


def ballistic_waypoints(
    release_position: np.ndarray,
    release_velocity: np.ndarray,
    flight_time: np.ndarray,
    count: int,
    gravity: float = 9.81,
) -> np.ndarray:
    """Drag-free ball centre positions at `count` equally spaced times from release to landing.

    Args:
        release_position, release_velocity: (N, 3).
        flight_time: (N,) s.
        count: waypoints per throw (≥ 2; the first is the release point, the last the landing).

    Returns:
        (N, count, 3) positions, m.
    """
    p0 = np.atleast_2d(release_position)
    v0 = np.atleast_2d(release_velocity)
    t = np.linspace(0.0, 1.0, count)[None, :] * np.asarray(flight_time)[:, None]  # (N, count)
    positions = p0[:, None, :] + v0[:, None, :] * t[..., None]
    positions[..., 2] -= 0.5 * gravity * t**2
    return positions
