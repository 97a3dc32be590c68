"""Where and when the ball lands, estimated online from noisy, gappy marker positions.

A throw's flight is nearly a parabola under gravity. Air drag bends it: on a tennis ball at
4–5 m/s it is 3–4 % of g, centimetres over a flight, so the fit weights recent points (its
memory, `memory_s`) and follows the bent path, while each step stays a parabola. The
estimator looks for the start of flight — a window of consecutive points that a ballistic fit
explains to within the gate — then grows the fit point by point: each new point is compared with
the fit's prediction, and one inside the gate joins it (a linear least-squares fit in p₀, v₀ per
axis with g known, kept as running sums, so an update costs O(1)). Two points in a row outside
the gate end the flight:

- if the ball is then at the floor (within `rest_margin_m` of resting height), it landed where
  the fit crosses resting height;
- if it is higher, something stopped it in the air: the ball was blocked (by an obstacle, or the
  robot) at that height. This is confirmed over the next `confirm_s`: a blocked ball then rests
  or falls freely (a fresh parabola); a ball still moving any other way was in the hand all
  along (the arm's swing can look ballistic for 0.1–0.2 s), and the search for the flight goes
  on.

Every accepted point gives a forecast of the landing (`final=False`); the end of flight gives the
final event. No landing is ever reported from fewer than `min_observations` flight points. If the
track is lost before the flight ends, `check_timeout` reports "not observed" (with the forecast,
if any) once `timeout_s` has passed without a final event.

The 1-σ horizontal uncertainty comes from the fit's covariance (residual variance × (AᵀA)⁻¹),
propagated to the landing instant, including the uncertainty of that instant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpn_hil.interface.landing import LandingEvent, LandingOutcome


@dataclass(frozen=True)
class LandingSettings:
    """Estimator settings.

    Attributes:
        gravity: m/s². ball_radius: m (resting height above the floor). floor_z: m.
        noise_m: 1-σ noise of a marker position (the emulated rig's median error is 0.3 mm).
        start_window_s: consecutive points spanning at least this long (and at least 5) must
            fit a parabola to start a flight ...
        start_tolerance: ... each within this many `noise_m` (a moving arm does not).
        max_rms: a flight whose fit residual (RMS per coordinate) exceeds this many `noise_m`
            is not ballistic. 5, not 3: within the fit's memory, drag still bends the path
            about a millimetre from the fit's parabola. With the memory, this and the gate
            judge the recent flight; only `max_acceleration_error` looks at all of it.
        max_acceleration_error: when a flight ends, a fit with free acceleration must find
            gravity to within this (m/s²) or 5 σ of its estimate, whichever is larger. The held
            ball on a smooth stretch of the arm's path can follow a parabola's one-step
            predictions for 0.1 s and more, never its acceleration.
        gate_m: a point farther than this from the fit's prediction does not belong to it.
        memory_s: s, how long the fit remembers a point (`BallisticFit`): air drag bends a
            thrown ball's path by centimetres from a parabola over a flight, so the gate
            compares each point with the parabola of the recent flight; None: of all of it.
            With 0.1 s and max_rms 5, 40 of 40 dragged throws are seen to land at 120 Hz
            (`python benchmarks/tracking_accuracy.py --drag`), and the accuracy without drag
            is as with the whole flight (docs/tracking.md); with the whole flight and max_rms
            3, dragged throws were reported blocked in mid-air (tests/tracking).
        min_flight_s: a flight that stops in the air sooner than this after it began was the
            arm's motion, not a throw, and is forgotten.
        min_observations: the fewest flight points a landing may be estimated from.
        rest_margin_m: a flight that ends within this of resting height ended on the floor, and
            one must start higher than this above it (a ball rolling on the floor fits a
            parabola over a window, as well as the marker noise allows).
        min_speed: m/s; a ball slower than this at the start of a window is not flying.
        confirm_s: how long after a flight stops in the air the ball is watched to confirm it
            was blocked.
        timeout_s: with no final event this long after the last point, report "not observed".
    """

    gravity: float = 9.81
    ball_radius: float = 0.033
    floor_z: float = 0.0
    noise_m: float = 0.0005
    start_window_s: float = 0.05
    start_tolerance: float = 4.0
    max_rms: float = 5.0
    max_acceleration_error: float = 1.5
    gate_m: float = 0.005
    memory_s: float | None = 0.1
    min_flight_s: float = 0.1
    min_observations: int = 8
    rest_margin_m: float = 0.04
    min_speed: float = 0.5
    confirm_s: float = 0.06
    timeout_s: float = 1.0


class BallisticFit:
    """Least-squares p(t) = p₀ + v₀ τ − ½ g τ² ẑ, τ = t − t₀, from running sums.

    With `memory_s`, a point's weight is exp(−age / memory_s): the fit is the parabola of the
    last tenth of a second or so, which follows a flight that air drag bends away from any one
    parabola. None: every point counts alike.
    """

    def __init__(self, gravity: float, t0: float, memory_s: float | None = None) -> None:
        self.gravity, self.t0 = gravity, t0
        self.memory_s = memory_s
        self.n = 0
        self._s = np.zeros(3)  # Σ1, Στ, Στ²
        self._y = np.zeros((2, 3))  # Σy, Σyτ per axis (y: position with gravity removed)
        self._yy = np.zeros(3)  # Σy² per axis
        self.last_time = t0

    def _gravity_free(self, tau: float, position: np.ndarray) -> np.ndarray:
        return position + np.array([0.0, 0.0, 0.5 * self.gravity * tau * tau])

    def add(self, time: float, position: np.ndarray) -> None:
        tau = time - self.t0
        y = self._gravity_free(tau, position)
        if self.memory_s is not None and self.n:
            decay = np.exp(-(time - self.last_time) / self.memory_s)
            self._s *= decay
            self._y *= decay
            self._yy *= decay
        self.n += 1
        self._s += (1.0, tau, tau * tau)
        self._y[0] += y
        self._y[1] += y * tau
        self._yy += y * y
        self.last_time = time

    def solve(self) -> tuple[np.ndarray, np.ndarray]:
        """(p₀, v₀), each (3,)."""
        s0, s1, s2 = self._s
        det = s0 * s2 - s1 * s1
        p0 = (s2 * self._y[0] - s1 * self._y[1]) / det
        v0 = (s0 * self._y[1] - s1 * self._y[0]) / det
        return p0, v0

    def predict(self, time: float) -> np.ndarray:
        p0, v0 = self.solve()
        tau = time - self.t0
        return p0 + v0 * tau - np.array([0.0, 0.0, 0.5 * self.gravity * tau * tau])

    def velocity(self, time: float) -> np.ndarray:
        _, v0 = self.solve()
        return v0 - np.array([0.0, 0.0, self.gravity * (time - self.t0)])

    def residual_variance(self) -> float:
        """Pooled per-coordinate residual variance (3n − 6 degrees of freedom, n the points'
        total weight)."""
        weight = float(self._s[0])
        if self.n <= 2 or weight <= 2.0:
            return 0.0
        p0, v0 = self.solve()
        s0, s1, s2 = self._s
        # Σ (y − p₀ − v₀τ)² expanded in the running sums.
        sse = (
            self._yy
            - 2 * p0 * self._y[0]
            - 2 * v0 * self._y[1]
            + p0 * p0 * s0
            + 2 * p0 * v0 * s1
            + v0 * v0 * s2
        )
        return float(max(sse.sum(), 0.0) / (3 * weight - 6))

    def crossing(self, height: float) -> float | None:
        """The later time the fit's z passes `height`, or None if it never does."""
        p0, v0 = self.solve()
        g = self.gravity
        disc = v0[2] ** 2 + 2 * g * (p0[2] - height)
        if disc < 0:
            return None
        return self.t0 + (v0[2] + np.sqrt(disc)) / g

    def horizontal_sigma(self, time: float, floor_variance: float) -> float:
        """1-σ horizontal error of the fit's (x, y) at `time`, including the time's own error."""
        s0, s1, s2 = self._s
        det = s0 * s2 - s1 * s1
        variance = max(self.residual_variance(), floor_variance)
        tau = time - self.t0
        # Var(p₀ + v₀ τ) = σ² [1 τ] (AᵀA)⁻¹ [1 τ]ᵀ with (AᵀA)⁻¹ = [[s2, −s1], [−s1, s0]] / det.
        along = variance * (s2 - 2 * s1 * tau + s0 * tau * tau) / det
        vz = self.velocity(time)[2]
        time_variance = along / max(vz * vz, 1e-6)
        vx, vy = self.velocity(time)[:2]
        return float(np.sqrt(2 * along + (vx * vx + vy * vy) * time_variance))


class LandingEstimator:
    """Online landing estimation for one throw at a time.

    Args:
        settings: `LandingSettings`.
    """

    def __init__(self, settings: LandingSettings | None = None) -> None:
        self.settings = settings or LandingSettings()
        # The fit's own residuals can be tiny by chance on a short flight; the uncertainty never
        # assumes better than the stated marker noise.
        self._floor_variance = self.settings.noise_m**2
        self.reset()

    def reset(self, throw_id: int = 0) -> None:
        """Forget everything; the next points belong to a new throw."""
        self.throw_id = throw_id
        self._window: list[tuple[float, np.ndarray]] = []
        self._fit: BallisticFit | None = None
        self._points: list[tuple[float, np.ndarray]] = []
        self._outliers: list[tuple[float, np.ndarray]] = []
        self._blocked: LandingEvent | None = None  # a stop in the air, until confirmed
        self._after: list[tuple[float, np.ndarray]] = []
        self._last_time: float | None = None
        self.final: LandingEvent | None = None
        self.forecast: LandingEvent | None = None

    @property
    def resting_height(self) -> float:
        return self.settings.floor_z + self.settings.ball_radius

    def update(self, time: float, position: np.ndarray) -> LandingEvent | None:
        """Feed one ball position; returns a forecast or the final event, or None.

        Points must come in increasing time (the tracker drops any that do not).
        """
        if self.final is not None:
            return None
        self._last_time = time
        if self._blocked is not None:
            return self._confirm_blocked(time, position)
        if self._fit is None:
            return self._look_for_flight(time, position)
        predicted = self._fit.predict(time)
        if np.linalg.norm(position - predicted) <= self.settings.gate_m:
            self._fit.add(time, position)
            self._points.append((time, position))
            self._outliers = []
            if not self._ballistic():
                self._forget_flight([(time, position)])
                return None
            return self._forecast()
        self._outliers.append((time, position))
        if len(self._outliers) < 2:
            return None
        return self._end_flight()

    def _look_for_flight(self, time: float, position: np.ndarray) -> LandingEvent | None:
        s = self.settings
        self._window.append((time, position))
        while len(self._window) > 5 and time - self._window[1][0] >= s.start_window_s:
            self._window.pop(0)
        if len(self._window) < 5 or time - self._window[0][0] < s.start_window_s:
            return None
        fit = BallisticFit(s.gravity, self._window[0][0], s.memory_s)
        for t, p in self._window:
            fit.add(t, p)
        worst = max(np.linalg.norm(p - fit.predict(t)) for t, p in self._window)
        moving = np.linalg.norm(fit.velocity(time)) >= s.min_speed
        # A ball rolling on the floor is no flight, though over one window a parabola fits its
        # straight path to within a millimetre or two: seen far from the cameras (0.7 mm
        # noise), 17 of 20 simulated rolls at 1 m/s were taken for a flight and "landed"
        # (tests/tracking/test_tracking.py).
        aloft = max(p[2] for _, p in self._window) - self.resting_height > s.rest_margin_m
        if worst <= s.start_tolerance * s.noise_m and moving and aloft:
            self._fit, self._points = fit, list(self._window)
            self._window = []
            return self._forecast()
        return None

    def _ballistic(self) -> bool:
        fit = self._fit
        return (
            fit is not None
            and fit.residual_variance() <= (self.settings.max_rms * self.settings.noise_m) ** 2
        )

    def _confirm_blocked(self, time: float, position: np.ndarray) -> LandingEvent | None:
        # Only called while a stop awaits confirmation; its time is always known.
        assert self._blocked is not None and self._blocked.time is not None
        self._after.append((time, position))
        if time - self._blocked.time < self.settings.confirm_s or len(self._after) < 4:
            return None
        positions = np.array([p for _, p in self._after])
        spread = np.linalg.norm(positions - positions.mean(axis=0), axis=1).max()
        at_rest = spread <= self.settings.start_tolerance * self.settings.noise_m
        if at_rest or self._accelerates_with_gravity(self._after):
            self.final, self._blocked = self._blocked, None
            return self.final
        # Still moving, not freely: the "flight" was the arm's swing. Look again from here.
        self._blocked = None
        self._forget_flight(self._after)
        return None

    def _accelerates_with_gravity(self, points: list[tuple[float, np.ndarray]]) -> bool:
        times = np.array([t for t, _ in points])
        positions = np.array([p for _, p in points])
        tau = times - times[0]
        design = np.column_stack([np.ones_like(tau), tau, 0.5 * tau * tau])
        coefficients, _, _, _ = np.linalg.lstsq(design, positions, rcond=None)
        residual = positions - design @ coefficients
        dof = max(len(tau) - 3, 1)
        variance = max(float((residual**2).sum()) / (3 * dof), self._floor_variance)
        sigma = np.sqrt(variance * np.linalg.inv(design.T @ design)[2, 2])
        error = np.linalg.norm(coefficients[2] - np.array([0.0, 0.0, -self.settings.gravity]))
        return bool(error <= max(self.settings.max_acceleration_error, 5 * sigma))

    def _forget_flight(self, restart_from: list[tuple[float, np.ndarray]]) -> None:
        self._fit, self._points = None, []
        self._window, self._outliers = list(restart_from)[-5:], []
        self.forecast = None

    def _landing_estimate(self, final: bool) -> LandingEvent | None:
        fit = self._fit
        if fit is None or fit.n < self.settings.min_observations:
            return None
        when = fit.crossing(self.resting_height)
        if when is None:
            return None
        point = fit.predict(when)[:2]
        sigma = fit.horizontal_sigma(when, self._floor_variance)
        return LandingEvent(
            LandingOutcome.LANDED,
            point,
            float(when),
            self.resting_height,
            sigma,
            fit.n,
            final,
            self.throw_id,
        )

    def _forecast(self) -> LandingEvent | None:
        self.forecast = self._landing_estimate(final=False)
        return self.forecast

    def _end_flight(self) -> LandingEvent | None:
        fit = self._fit
        assert fit is not None
        end_time = self._outliers[0][0]
        height = float(min(p[2] for _, p in self._outliers))
        on_floor = height - self.resting_height <= self.settings.rest_margin_m
        if (
            fit.n < self.settings.min_observations
            or (not on_floor and end_time - fit.t0 < self.settings.min_flight_s)
            or not self._accelerates_with_gravity(self._points)
        ):
            # Too short to be a throw (a stretch of the arm's swing that looked ballistic):
            # forget it and look again from the points that broke it.
            self._forget_flight(self._outliers)
            return None
        if on_floor:
            self.final = self._landing_estimate(final=True)
            return self.final
        # Stopped in the air: where the flight was when it stopped, once confirmed.
        point = fit.predict(end_time)[:2]
        sigma = fit.horizontal_sigma(end_time, self._floor_variance)
        self._blocked = LandingEvent(
            LandingOutcome.BLOCKED,
            point,
            float(end_time),
            height,
            sigma,
            fit.n,
            True,
            self.throw_id,
        )
        self._after, self._outliers = list(self._outliers), []
        return None

    def check_timeout(self, now: float) -> LandingEvent | None:
        """The "not observed" event once `timeout_s` passed since the last point, else None."""
        if self.final is not None or self._last_time is None:
            return None
        if now - self._last_time < self.settings.timeout_s:
            return None
        if self._blocked is not None:
            # Stopped in the air and then out of sight (behind what stopped it): blocked.
            self.final, self._blocked = self._blocked, None
            return self.final
        forecast = self._landing_estimate(final=True)
        self.final = LandingEvent(
            LandingOutcome.NOT_OBSERVED,
            None if forecast is None else forecast.point,
            None if forecast is None else forecast.time,
            None,
            float("inf") if forecast is None else forecast.uncertainty_m,
            0 if self._fit is None else self._fit.n,
            True,
            self.throw_id,
        )
        return self.final
