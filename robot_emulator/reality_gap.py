"""A reality gap for the emulator: what a real Baxter does differently from the ideal world.

Replayed on the real Baxter, a throw recorded in simulation does not land where it was recorded
(paper IV.B: the real arm's errors are "comparable" to the simulated ones, not equal). The
emulator is ideal unless told otherwise: the gripper opens at the commanded instant, the joints
follow the command exactly, the ball leaves the gripper with the gripper point's velocity and
flies in vacuum, and the joint sensors are perfectly calibrated. `RealityGap` switches on, seeded,
the five ways a real arm differs:

- release delay and jitter: the gripper opens late, by a random amount;
- joint velocity tracking error at release: per joint, a relative gain error fixed for the
  session plus noise drawn for every throw;
- ball slip: the ball leaves with a small random change of velocity;
- air drag: quadratic drag on the ball in flight (pybullet has none);
- a per-session joint-offset bias: the arm's true joint angles differ from what its sensors
  report (and the command is followed in the sensors' frame) by a constant offset, as after a
  calibration drift.

Everything random comes from `seed`: the session's draws (the gain errors and the offsets) from
one stream, each throw's (release lag, velocity noise, slip) from a stream of its own, keyed by
the throw's index in the session. A gap off (the default) changes nothing, bit for bit.

The defaults are the "baxter" preset's magnitudes; the docstring of `RealityGap` gives the
source of each, or says that it is an assumption.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

__all__ = ["PRESETS", "GapSession", "RealityGap", "ThrowDraw", "log_gap", "velocity_error_profile"]

# s: the joint velocity error is built up and taken back within about ±2 of these around the
# release, so that the joints' positions at release (and the start of the throw) are unchanged.
VELOCITY_ERROR_WINDOW_S = 0.05

# Plausibility bounds: a value beyond them is a unit mistake (ms for s, degrees for rad).
_BOUNDS = {
    "release_delay_s": 0.2,
    "release_jitter_s": 0.1,
    "velocity_gain_sd": 0.5,
    "velocity_noise_rad_s": 1.0,
    "slip_sd": 0.5,
    "joint_bias_rad": math.radians(5.0),
}

_UNITS = {
    "release_delay_s": "s",
    "release_jitter_s": "s",
    "velocity_gain_sd": "a fraction: 0.02 is 2 %",
    "velocity_noise_rad_s": "rad/s",
    "slip_sd": "a fraction of the release speed",
    "joint_bias_rad": "rad",
}


@dataclass(frozen=True)
class RealityGap:
    """How the emulated arm differs from the ideal one; off unless `enabled`.

    The magnitudes below are the "baxter" preset (`RealityGap.preset("baxter")`, or
    `enabled=True` alone). Set one to 0 (or `drag` to False) to leave that effect out.

    Attributes:
        enabled: switch the gap on. False (the default): every effect is off, whatever the
            magnitudes say, and the emulator runs exactly as without a gap.
        seed: seeds every draw (non-negative integer). The session's draws (velocity gain errors,
            joint offsets) come once from it; each throw's from its own stream (seed, throw
            index), so throw k of a session is the same whatever other magnitudes are set.
        release_delay_s: s, mean delay of the gripper opening after the commanded instant.
            The lag actually drawn is max(0, N(release_delay_s, release_jitter_s)): a gripper
            cannot open early. Default 10 ms, an assumption: no measurement of Baxter's gripper
            latency is published; it is one cycle of Baxter's 100 Hz state/command loop (joint
            states and gripper state are published at 100 Hz, Rethink SDK wiki) plus the few ms
            the fingers take to part. For scale, measured in this stack: the wire-robot smoke
            runs in which the driver released 18 ms late on a loaded host landed 8–10 cm off
            (docs/real_arms.md).
        release_jitter_s: s, standard deviation of that delay. Default 5 ms, an assumption
            (half a 100 Hz cycle).
        velocity_gain_sd: standard deviation of the per-joint relative error of the joint
            velocity at release, drawn once per session: joint j releases at
            (1 + g_j)·θ̇_j + n_j with g_j ~ N(0, velocity_gain_sd). Default 0.02 (2 %), an
            assumption of the right order: Rethink documents the JTAS's modes as trading
            accuracy for speed without numbers (SDK wiki, Joint Trajectory Action Server), and
            the Baxter motor model Klampt fitted to Rethink's data still misses it by up to 1.8°
            RMSE (krishauser/Klampt data/robots/baxter.rob): a few per cent of a throw's joint
            excursion.
        velocity_noise_rad_s: rad/s, standard deviation of n_j, drawn for every throw.
            Default 0.02 rad/s, an assumption (1 % of a fast joint's 1.5–2 rad/s at release).
        slip_sd: standard deviation of each component of the ball's velocity change at release,
            as a fraction of its release speed (the ball slipping along the opening fingers).
            Default 0.01, an assumption.
        drag: quadratic air drag on the ball in flight, a = −k|v|v with k from the ball's radius,
            mass, drag coefficient and air density in `gpn_hil.robot.config.BallConfig`
            (tennis ball, C_d 0.5, ρ 1.2 kg/m³: sphere drag at the Reynolds numbers of a throw).
            Physics, not a guess; default on.
        joint_bias_rad: rad, each joint's offset between the true and the reported angle is
            drawn once per session, uniform in ±joint_bias_rad. Default 0.5° (0.0087 rad), an
            assumption: Rethink asks for the arms to be re-tared weekly and recalibrated monthly
            so that "position and force sensors work well" (SDK wiki FAQ), i.e. the joint
            sensors drift between calibrations; by how much is not published.

    Raises:
        ValueError: a field of the wrong type, negative, not finite or implausibly large (the
            message names the field, its unit and the preset's value).
    """

    enabled: bool = False
    seed: int = 0
    release_delay_s: float = 0.010
    release_jitter_s: float = 0.005
    velocity_gain_sd: float = 0.02
    velocity_noise_rad_s: float = 0.02
    slip_sd: float = 0.01
    drag: bool = True
    joint_bias_rad: float = math.radians(0.5)

    def __post_init__(self) -> None:
        for name in ("enabled", "drag"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"reality_gap.{name} must be true or false, got {getattr(self, name)!r}"
                )
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"reality_gap.seed must be a non-negative integer, got {seed!r}")
        object.__setattr__(self, "seed", int(seed))
        for name, bound in _BOUNDS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise ValueError(f"reality_gap.{name} must be a number, got {value!r}{_hint(name)}")
            value = float(value)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(
                    f"reality_gap.{name} must be a finite number ≥ 0, got {value!r}{_hint(name)}"
                )
            if value > bound:
                raise ValueError(
                    f"reality_gap.{name} = {value:g} is beyond the plausible {bound:g} "
                    f"({_UNITS[name]}): check the unit{_hint(name)}"
                )
            object.__setattr__(self, name, value)

    # -- building one -------------------------------------------------------------------------

    @classmethod
    def off(cls) -> RealityGap:
        """No gap: the ideal emulator."""
        return cls()

    @classmethod
    def preset(cls, name: str, seed: int = 0) -> RealityGap:
        """A named gap ("baxter", or "off") with `seed`.

        Raises:
            ValueError: an unknown name (the message lists the known ones).
        """
        if name not in PRESETS:
            raise ValueError(f"unknown reality gap preset {name!r}; known: {sorted(PRESETS)}")
        return replace(PRESETS[name], seed=seed)

    @classmethod
    def only(cls, seed: int = 0, **magnitudes: Any) -> RealityGap:
        """Enabled with only the effects given in `magnitudes` (every other one off), e.g.
        `RealityGap.only(drag=True)`; for experiments that isolate one effect.

        Raises:
            ValueError: an unknown effect, or a bad magnitude.
        """
        unknown = sorted(set(magnitudes) - {*_BOUNDS, "drag"})
        if unknown:
            raise ValueError(
                f"unknown reality gap effect(s) {unknown}; known: {[*_BOUNDS, 'drag']}"
            )
        values: dict[str, Any] = {**dict.fromkeys(_BOUNDS, 0.0), "drag": False, **magnitudes}
        return cls(enabled=True, seed=seed, **values)

    @classmethod
    def from_config(cls, value: object, source: str = "reality_gap") -> RealityGap:
        """The gap a config value names: what `"reality_gap"` may be in a driver's JSON config.

        Args:
            value: a `RealityGap`; None or false (off); true (the "baxter" preset); a preset name
                ("baxter", "off"); or a mapping of `RealityGap` fields, which switches the gap
                on ("enabled" defaults to true there) with the "baxter" magnitudes for every
                field it leaves out, e.g. {"seed": 3} or {"seed": 3, "drag": false}.
            source: where the value came from, for the error message.

        Raises:
            ValueError: anything else, unknown fields, or bad values (naming them).
        """
        if isinstance(value, RealityGap):
            return value
        if value is None or value is False:
            return cls.off()
        if value is True:
            return cls.preset("baxter")
        if isinstance(value, str):
            try:
                return cls.preset(value)
            except ValueError as exc:
                raise ValueError(f"{source}: {exc}") from exc
        if isinstance(value, Mapping):
            known = {f.name for f in fields(cls)}
            unknown = sorted(set(value) - known)
            if unknown:
                raise ValueError(f"{source}: unknown setting(s) {unknown}; known: {sorted(known)}")
            return cls(**{"enabled": True, **value})  # its errors name reality_gap.<field>
        raise ValueError(
            f"{source}: a reality gap is true/false, a preset name ({sorted(PRESETS)}) or an "
            f"object of settings, got {value!r}"
        )

    @classmethod
    def from_spec(cls, spec: str, source: str) -> RealityGap:
        """The gap a command-line value names: a preset name, or any config value as JSON
        (`from_config`), e.g. 'baxter', '{"seed": 3}' or 'true'.

        Raises:
            ValueError: not JSON where it starts with "{", or what `from_config` refuses; the
                message starts with `source` and the value.
        """
        spec = spec.strip()
        where = f"{source} {spec}"
        try:
            value = json.loads(spec)
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            if spec.startswith("{"):
                raise ValueError(f"{where}: {exc}") from exc
            value = spec  # a bare preset name
        try:
            return cls.from_config(value, where)
        except ValueError as exc:
            if str(exc).startswith(where):
                raise
            raise ValueError(f"{where}: {exc}") from exc  # a setting's own error

    def to_config(self) -> dict:
        """The JSON-able mapping `from_config` turns back into this gap."""
        return asdict(self)

    # -- what it does -------------------------------------------------------------------------

    @property
    def drag_on(self) -> bool:
        """Whether the ball flies with air drag."""
        return self.enabled and self.drag

    @property
    def moves_release(self) -> bool:
        """Whether the release instant is drawn (a delay or jitter is set)."""
        return self.enabled and (self.release_delay_s > 0.0 or self.release_jitter_s > 0.0)

    @property
    def perturbs_velocity(self) -> bool:
        """Whether the joint velocities at release carry an error."""
        return self.enabled and (self.velocity_gain_sd > 0.0 or self.velocity_noise_rad_s > 0.0)

    @property
    def slips(self) -> bool:
        """Whether the ball slips at release."""
        return self.enabled and self.slip_sd > 0.0

    @property
    def biased(self) -> bool:
        """Whether the joints carry a calibration offset."""
        return self.enabled and self.joint_bias_rad > 0.0

    def describe(self) -> str:
        """One line saying which gap this is, for logs and the demo, e.g.
        "reality gap 'baxter' (seed 3): release 10±5 ms late, ..." or "reality gap off"."""
        if not self.enabled:
            return "reality gap off (ideal emulator)"
        name = next(
            (
                f" {key!r}"
                for key, preset in PRESETS.items()
                if preset.enabled and replace(preset, seed=self.seed) == self
            ),
            "",
        )
        effects = []
        if self.moves_release:
            effects.append(
                f"release {self.release_delay_s * 1e3:g}±{self.release_jitter_s * 1e3:g} ms late"
            )
        if self.perturbs_velocity:
            effects.append(
                f"joint velocity at release off by a {self.velocity_gain_sd * 100:g} % (sd) "
                f"gain error per joint + {self.velocity_noise_rad_s:g} rad/s (sd) noise"
            )
        if self.slips:
            effects.append(f"ball slip {self.slip_sd * 100:g} % of speed (sd)")
        if self.drag_on:
            effects.append("air drag")
        if self.biased:
            effects.append(f"joint offsets within ±{math.degrees(self.joint_bias_rad):.2g}°")
        listed = ", ".join(effects) if effects else "no effect set"
        return f"reality gap{name} (seed {self.seed}): {listed}"

    def session(self, n_joints: int = 7) -> GapSession:
        """The session's draws: what one emulator (one driver run) keeps throughout."""
        return GapSession(self, n_joints)


def _hint(name: str) -> str:
    # The field defaults are the "baxter" magnitudes.
    default = next(f.default for f in fields(RealityGap) if f.name == name)
    return f"; the 'baxter' preset uses {default:g}"


PRESETS: dict[str, RealityGap] = {"baxter": RealityGap(enabled=True), "off": RealityGap()}


@dataclass(frozen=True)
class ThrowDraw:
    """One throw's share of the gap.

    Attributes:
        release_lag_s: s the gripper opens after the commanded instant (≥ 0).
        velocity_noise: (n_joints,) rad/s added to the joint velocities at release.
        slip: (3,) the ball's velocity change at release per m/s of its release speed.
    """

    release_lag_s: float
    velocity_noise: np.ndarray
    slip: np.ndarray


class GapSession:
    """The draws of one session (one emulator) under a `RealityGap`.

    Attributes:
        gap: the gap.
        joint_bias: (n_joints,) rad, true minus reported joint angle, fixed for the session;
            None when the gap has no bias.
        velocity_gain: (n_joints,) relative error of each joint's velocity at release, fixed for
            the session; None when the gap has no velocity error.
    """

    def __init__(self, gap: RealityGap, n_joints: int = 7) -> None:
        self.gap = gap
        self.n_joints = n_joints
        self._throws = 0
        # Standard draws first, scaled after: a magnitude set to 0 leaves the others' draws as
        # they were.
        rng = np.random.default_rng([gap.seed, 0])
        unit_bias = rng.uniform(-1.0, 1.0, n_joints)
        unit_gain = rng.standard_normal(n_joints)
        self.joint_bias = unit_bias * gap.joint_bias_rad if gap.biased else None
        self.velocity_gain = unit_gain * gap.velocity_gain_sd if gap.perturbs_velocity else None

    @property
    def throws(self) -> int:
        """How many throws have drawn so far."""
        return self._throws

    def next_throw(self) -> ThrowDraw:
        """The next throw's draws (stream (seed, 1, index)); zeros when the gap is off."""
        gap = self.gap
        rng = np.random.default_rng([gap.seed, 1, self._throws])
        self._throws += 1
        lag = float(rng.standard_normal())
        noise = rng.standard_normal(self.n_joints)
        slip = rng.standard_normal(3)
        return ThrowDraw(
            release_lag_s=(
                max(0.0, gap.release_delay_s + gap.release_jitter_s * lag)
                if gap.moves_release
                else 0.0
            ),
            velocity_noise=noise * gap.velocity_noise_rad_s
            if gap.perturbs_velocity
            else np.zeros(self.n_joints),
            slip=slip * gap.slip_sd if gap.slips else np.zeros(3),
        )

    def release_velocity_error(self, draw: ThrowDraw, velocities: np.ndarray) -> np.ndarray:
        """(n_joints,) rad/s the joints' velocities at release differ from the commanded
        (n_joints,) `velocities`: gain error times them, plus the throw's noise."""
        if self.velocity_gain is None:
            return np.zeros(self.n_joints)
        return self.velocity_gain * np.asarray(velocities, float) + draw.velocity_noise

    def describe_draws(self) -> str:
        """The session's draws in one line (for the driver's start-up log)."""
        parts = []
        if self.joint_bias is not None:
            offsets = ", ".join(f"{v:+.2f}" for v in np.degrees(self.joint_bias))
            parts.append(f"joint offsets [{offsets}]°")
        if self.velocity_gain is not None:
            gains = ", ".join(f"{v * 100:+.1f}" for v in self.velocity_gain)
            parts.append(f"velocity gain errors [{gains}] %")
        return "; ".join(parts) if parts else "no session draws"


def log_gap(log: logging.Logger, gap: RealityGap, session: GapSession) -> None:
    """Say at start-up which world the throws run in, so whoever reads the log (the demo, a
    session) knows: a gap that is on, with `session`'s draws, as a warning (it shows without
    -v); an ideal world at info."""
    if gap.enabled:
        log.warning("%s; %s", gap.describe(), session.describe_draws())
    else:
        log.info("%s", gap.describe())


def velocity_error_profile(times: np.ndarray, release: float) -> tuple[np.ndarray, np.ndarray]:
    """The shape of a joint velocity error of 1 rad/s at `release`, in position and velocity.

    w(s) = s·exp(−(s/σ)²) with s = t − release and σ = `VELOCITY_ERROR_WINDOW_S`: its
    derivative is 1 at the release and it vanishes (with its derivative) a few σ away, so the
    joint moves off its commanded path only around the release, by at most 0.43·σ per rad/s.

    Args:
        times: (K,) s.
        release: s.

    Returns:
        (K,) w in rad per rad/s, and (K,) w' (dimensionless).
    """
    u = (np.asarray(times, float) - release) / VELOCITY_ERROR_WINDOW_S
    bell = np.exp(-(u**2))
    return u * VELOCITY_ERROR_WINDOW_S * bell, bell * (1.0 - 2.0 * u**2)
