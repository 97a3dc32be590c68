"""How far a throw's landing moves when the arm is a little off its commanded joint speeds.

A robot that infers its joint velocities from position commands (Baxter in POSITION mode at
100 Hz: 6–17 % median, 46–58 % p90 off at release through the emulated wire with the reality
gap, in stop 40's runs of `benchmarks/wild_throws.py`, `docs/real_arms.md`) releases the ball
at the commanded place with the joints off their commanded speeds, each joint by its own
amount. Throws to the same point differ several-fold in how much that moves the landing: one
whose joints' contributions to the ball's velocity add up along its flight averages their
errors out; one whose joints work against each other (large speeds cancelling) magnifies them.

`speed_sensitivity` is the root-mean-square landing shift for independent relative errors of
standard deviation σ on each of the 7 joint speeds, linearised about the commanded throw:

    ℓ(θ̇ ∘ (1 + ε)) ≈ ℓ(θ̇) + Σ_j ε_j D_j,   D_j = ∂ℓ/∂v · v_j,   v_j = J_j θ̇_j,

so E‖Δℓ‖² = σ² Σ_j ‖D_j‖², with v_j the ball's velocity due to joint j alone (exact: the
release velocity is linear in θ̇) and ∂ℓ/∂v the flight's derivative (central differences of the
forward model's own flight to the floor, drag-free or with drag as it is built). Numpy,
batched: one forward kinematics and one flight of 14 N balls.
"""

from __future__ import annotations

import numpy as np

from gpn_hil.throw.ballistics import flight_to_floor
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import VELOCITIES

# σ of the relative joint-speed error the ordering is computed for; the ranking it gives does
# not depend on it (the shift is proportional to σ), only the printed sizes do.
DEFAULT_SPEED_ERROR = 0.10
# Central-difference step of the flight, as a share of each joint's velocity contribution.
_STEP = 1e-3


def speed_sensitivity(
    forward: ForwardModel, policies: np.ndarray, speed_error: float = DEFAULT_SPEED_ERROR
) -> np.ndarray:
    """(N,) root-mean-square landing shift, m, of (N, 15) `policies` when each joint's speed at
    release is off by an independent relative error of standard deviation `speed_error`
    (linearised, as the module says). NaN where the forward model gives no landing."""
    policies = np.atleast_2d(np.asarray(policies, float))
    n = len(policies)
    model = forward.model
    position, columns = forward.release_jacobian(policies)
    # The ball's velocity from each joint alone, (7, N, 3), and from all of them.
    per_joint = np.moveaxis(columns * policies[:, VELOCITIES, None], 1, 0)
    velocity = per_joint.sum(axis=0)
    # Landing of v ± step·v_j for every joint j, in one flight call of 14 N balls.
    step = _STEP * per_joint
    moved = np.concatenate([velocity + step, velocity - step]).reshape(14 * n, 3)
    starts = np.tile(position, (14, 1))
    landing, _ = flight_to_floor(
        starts, moved, model.ball_radius, model.config.gravity, forward.drag
    )
    landing = landing.reshape(2, 7, n, 2)
    derivative = (landing[0] - landing[1]) / (2.0 * _STEP)  # (7, n, 2): D_j
    return speed_error * np.sqrt(np.sum(derivative**2, axis=(0, 2)))
