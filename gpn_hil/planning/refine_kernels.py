"""The refiner's inner loops, compiled with numba: the arm's chain to the ball at release with
its derivatives, the damped least-norm landing step, and the joint-range check with its
shortfalls.

`CandidateRefiner` evaluates the ball's release position and velocity of n policies and their
derivatives by the joint angles and rates for every Gauss–Newton step. In numpy that is some
sixty array operations on (n, 7, 3) stacks, each a few microseconds of dispatch whatever n is:
0.48 ms for 64 policies and 0.36 ms for 8 on the development machine, with a refinement
evaluating 6–9 times. Compiled as one loop over the policies it takes 38 and 11 µs. The landing
step (a 2 × 2 solve per policy, the cap and the frozen components) likewise: 0.25 ms for 64 in
numpy. The constants are the refiner's (the chain of `ArmKinematics.joint_steps` with each
joint's Rodrigues terms folded in), so there is no second copy of the robot here, only the
arithmetic; `tests/planning/test_refine_kernels.py` holds each kernel to the numpy form it
replaced.

The first call in a process compiles a kernel (about 3 s), or loads it from numba's cache
(`cache=True`: beside this file where that is writable, else in the user's cache directory;
about 0.4 s).
"""

from __future__ import annotations

import numba
import numpy as np

from gpn_hil.throw.policy import POLICY_DIM, RELEASE_TIME


@numba.njit(cache=True)
def release_chain(
    q: np.ndarray,
    qd: np.ndarray,
    fixed: np.ndarray,
    sines: np.ndarray,
    versines: np.ndarray,
    translations: np.ndarray,
    joint_axes: np.ndarray,
    ball: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ball centre and velocity at release, and their derivatives by θ and θ̇.

    Joint i's step is T_i Rot(a_i, θ_i) = F_i + sin θ_i F_i K_i + (1 − cos θ_i) F_i K_i², after
    the translation t_i; joint i's axis in the world is R_{i−1} F_i a_i.

    Args:
        q, qd: (n, 7) joint angles θ_T, rad, and rates θ̇_T, rad/s.
        fixed, sines, versines: (7, 3, 3) F_i, F_i K_i and F_i K_i².
        translations: (7, 3) t_i, m. joint_axes: (7, 3) F_i a_i.
        ball: (3,) the ball centre in the last joint's moving frame, m.

    Returns:
        position (n, 3) m; velocity (n, 3) m/s; columns (n, 7, 3), dp/dθ_j = dv/dθ̇_j
        = a_j × (p − o_j); dv_dq (n, 7, 3), dv/dθ_j = a_j × Σ_{i>j} θ̇_i c_i
        + (Σ_{i≤j} θ̇_i a_i) × c_j.
    """
    n = q.shape[0]
    position = np.empty((n, 3))
    velocity = np.empty((n, 3))
    columns = np.empty((n, 7, 3))
    dv_dq = np.empty((n, 7, 3))
    origins = np.empty((7, 3))
    axes = np.empty((7, 3))
    frame = np.empty((3, 3))  # the moving frame after the joints so far
    step = np.empty((3, 3))
    product = np.empty((3, 3))
    origin = np.empty(3)
    for k in range(n):
        for i in range(7):
            sine, versine = np.sin(q[k, i]), 1.0 - np.cos(q[k, i])
            for a in range(3):
                for b in range(3):
                    step[a, b] = (
                        fixed[i, a, b] + sine * sines[i, a, b] + versine * versines[i, a, b]
                    )
            if i == 0:  # before joint 0 the moving frame is the world's
                for a in range(3):
                    origin[a] = translations[0, a]
                    axes[0, a] = joint_axes[0, a]
                    for b in range(3):
                        frame[a, b] = step[a, b]
            else:
                for a in range(3):
                    moved, axis = 0.0, 0.0
                    for b in range(3):
                        moved += frame[a, b] * translations[i, b]
                        axis += frame[a, b] * joint_axes[i, b]
                    origin[a] += moved
                    axes[i, a] = axis
                for a in range(3):
                    for b in range(3):
                        total = 0.0
                        for c in range(3):
                            total += frame[a, c] * step[c, b]
                        product[a, b] = total
                frame[:, :] = product
            origins[i, :] = origin
        for a in range(3):
            total = origin[a]
            for b in range(3):
                total += frame[a, b] * ball[b]
            position[k, a] = total
        vx = vy = vz = 0.0
        for j in range(7):
            dx = position[k, 0] - origins[j, 0]
            dy = position[k, 1] - origins[j, 1]
            dz = position[k, 2] - origins[j, 2]
            ax, ay, az = axes[j, 0], axes[j, 1], axes[j, 2]
            cx, cy, cz = ay * dz - az * dy, az * dx - ax * dz, ax * dy - ay * dx
            columns[k, j, 0], columns[k, j, 1], columns[k, j, 2] = cx, cy, cz
            vx += qd[k, j] * cx
            vy += qd[k, j] * cy
            vz += qd[k, j] * cz
        velocity[k, 0], velocity[k, 1], velocity[k, 2] = vx, vy, vz
        wx = wy = wz = 0.0  # Σ_{i≤j} θ̇_i c_i, so that Σ_{i>j} θ̇_i c_i = v − w
        ux = uy = uz = 0.0  # Σ_{i≤j} θ̇_i a_i
        for j in range(7):
            rate = qd[k, j]
            ax, ay, az = axes[j, 0], axes[j, 1], axes[j, 2]
            cx, cy, cz = columns[k, j, 0], columns[k, j, 1], columns[k, j, 2]
            wx += rate * cx
            wy += rate * cy
            wz += rate * cz
            ux += rate * ax
            uy += rate * ay
            uz += rate * az
            ex, ey, ez = vx - wx, vy - wy, vz - wz
            dv_dq[k, j, 0] = (ay * ez - az * ey) + (uy * cz - uz * cy)
            dv_dq[k, j, 1] = (az * ex - ax * ez) + (uz * cx - ux * cz)
            dv_dq[k, j, 2] = (ax * ey - ay * ex) + (ux * cy - uy * cx)
    return position, velocity, columns, dv_dq


@numba.njit(cache=True)
def landing_steps(
    policies: np.ndarray,
    jacobian: np.ndarray,
    landing: np.ndarray,
    target: np.ndarray,
    width: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    damping: float,
    max_step: float,
) -> np.ndarray:
    """One damped least-norm step of each policy toward `target`, in box-width units, capped
    at `max_step`, with the components it would push beyond the box frozen (and the step taken
    again without them, once), then clipped into [lower, upper] (`CandidateRefiner`'s landing
    step: Δ = Jᵀ (J Jᵀ + λ I)⁻¹ r, λ = damping × tr(J Jᵀ) / 2).

    Args:
        policies: (n, 15). jacobian: (n, 2, 15) of the landing. landing: (n, 2) m.
        target: (2,) m. width, lower, upper: (15,) the box.

    Returns:
        (n, 15) the policies after the step.
    """
    n, dim = policies.shape
    stepped = np.empty((n, dim))
    scaled = np.empty((2, dim))
    step = np.empty(dim)
    free = np.empty(dim, dtype=np.bool_)
    for k in range(n):
        r0, r1 = target[0] - landing[k, 0], target[1] - landing[k, 1]
        free[:] = True
        for _ in range(2):
            n00 = n01 = n11 = 0.0
            for c in range(dim):
                keep = 1.0 if free[c] else 0.0
                scaled[0, c] = jacobian[k, 0, c] * width[c] * keep
                scaled[1, c] = jacobian[k, 1, c] * width[c] * keep
                n00 += scaled[0, c] * scaled[0, c]
                n01 += scaled[0, c] * scaled[1, c]
                n11 += scaled[1, c] * scaled[1, c]
            ridge = damping * (n00 + n11) / 2 + 1e-300
            n00 += ridge
            n11 += ridge
            determinant = n00 * n11 - n01 * n01
            if determinant > 0.0:
                y0 = (n11 * r0 - n01 * r1) / determinant
                y1 = (n00 * r1 - n01 * r0) / determinant
            else:  # every free column is zero (the rest held at the box): no step
                y0 = y1 = 0.0
            norm = 0.0
            for c in range(dim):
                step[c] = scaled[0, c] * y0 + scaled[1, c] * y1
                norm += step[c] * step[c]
            shrink = min(1.0, max_step / max(np.sqrt(norm), 1e-300))
            newly_held = False
            for c in range(dim):
                step[c] *= shrink
                held = (policies[k, c] <= lower[c] and step[c] < 0) or (
                    policies[k, c] >= upper[c] and step[c] > 0
                )
                if held and free[c]:
                    free[c] = False
                    newly_held = True
            if not newly_held:
                break
        for c in range(dim):
            stepped[k, c] = min(max(policies[k, c] + step[c] * width[c], lower[c]), upper[c])
    return stepped


@numba.njit(cache=True, error_model="numpy")
def range_shortfalls(
    policies: np.ndarray,
    start: np.ndarray,
    own_stop: np.ndarray,
    run_up_rate: np.ndarray,
    stop_slope: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float,
    gradients: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The joint-range slack of the approach's run-up, the Eq. 3 cubic's interior extremum and
    the follow-through's end (`CandidateRefiner._range`), and the shortfalls below `margin`.

    Args:
        policies: (n, 15). start: (7,) θ_0, rad. own_stop, run_up_rate, stop_slope: (n, 7) each
            joint's stop time from θ̇_T, d(½ T v)/dv and dT/dv
            (`CandidateRefiner.jerk_limited_stop`).
        lower, upper: (7,) the range, rad. margin: rad.
        gradients: whether to list the shortfalls (else none are).

    Returns:
        slack (n,) the smallest room to the range, rad; and the shortfalls, in the order of
        (place, side, policy, joint): row (R,), deficit (R,) rad, gradient (R, 15) of the room.
    """
    n = policies.shape[0]
    room = np.empty((3, 2, n, 7))
    d_theta = np.empty((3, n, 7))
    d_rate = np.empty((3, n, 7))
    d_time = np.zeros((3, n, 7))
    slowest = np.empty(n, dtype=np.int64)
    slack = np.empty(n)
    for k in range(n):
        t_T = policies[k, RELEASE_TIME]
        slowest[k] = np.argmax(own_stop[k])
        half_stop = 0.5 * own_stop[k, slowest[k]]
        smallest = np.inf
        for j in range(7):
            theta, rate = policies[k, j], policies[k, 7 + j]
            lead_rate = t_T * rate
            travel = theta - start[j]
            # dθ/ds = 6s(1 − s) Δ + (3s² − 2s) t_T θ̇_T vanishes inside (0, 1) at most once.
            s = (2 * lead_rate - 6 * travel) / (3 * lead_rate - 6 * travel)
            inside = np.isfinite(s) and 0 < s < 1
            if not inside:
                s = 1.0
            blend, lead = 3 * s**2 - 2 * s**3, s**3 - s**2
            # Without an interior extremum the cubic's extremes are θ_0 and θ_T, both in range.
            extremum = start[j] + blend * travel + lead * lead_rate if inside else start[j]
            values = (theta - 0.5 * own_stop[k, j] * rate, extremum, theta + half_stop * rate)
            for place in range(3):
                room[place, 0, k, j] = values[place] - lower[j]
                room[place, 1, k, j] = upper[j] - values[place]
                # np.minimum, as numpy's min, keeps a NaN (a NaN policy is not in range).
                smallest = np.minimum(smallest, room[place, 0, k, j])
                smallest = np.minimum(smallest, room[place, 1, k, j])
            # d/dθ_T, d/dθ̇_T and d/dt_T of each place (at an extremum, dθ/ds = 0).
            d_theta[0, k, j], d_theta[2, k, j] = 1.0, 1.0
            d_theta[1, k, j] = blend if inside else 0.0  # no extremum: θ_0 fixed
            d_rate[0, k, j], d_rate[1, k, j] = -run_up_rate[k, j], lead * t_T
            d_rate[2, k, j] = half_stop
            d_time[1, k, j] = lead * rate
        slack[k] = smallest
    count = 0
    if gradients:
        for place in range(3):
            for side in range(2):
                for k in range(n):
                    for j in range(7):
                        if room[place, side, k, j] < margin:
                            count += 1
    row = np.empty(count, dtype=np.int64)
    deficit = np.empty(count)
    gradient = np.zeros((count, POLICY_DIM))
    if not gradients:
        return slack, row, deficit, gradient
    r = 0
    for place in range(3):
        for side in range(2):
            sign = 1.0 - 2.0 * side  # the upper side's room shrinks as the value grows
            for k in range(n):
                for j in range(7):
                    if not room[place, side, k, j] < margin:
                        continue
                    row[r], deficit[r] = k, margin - room[place, side, k, j]
                    gradient[r, j] = sign * d_theta[place, k, j]
                    gradient[r, 7 + j] = sign * d_rate[place, k, j]
                    gradient[r, RELEASE_TIME] = sign * d_time[place, k, j]
                    if place == 2:
                        # The end moves with the slowest joint's speed through its stop time.
                        end_through_slowest = 0.5 * policies[k, 7 + j] * stop_slope[k, slowest[k]]
                        gradient[r, 7 + slowest[k]] += sign * end_through_slowest
                    r += 1
    return slack, row, deficit, gradient
