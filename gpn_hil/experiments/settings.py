"""What the experiments run with: sizes, thresholds and seeds, checked before any work."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any

# The stacks Experiment 1 is thrown through for Fig. 2's third column (`through_stack.COLUMNS`).
STACK_COLUMNS = (
    "emulator",
    "emulator+gap",
    "baxter",
    "baxter+gap",
    "baxter-velocity+gap",
    "baxter+gap+robust",
)


class SettingsError(ValueError):
    """Experiment parameters that cannot be run; the message says which and why."""


@dataclass(frozen=True)
class ExperimentSettings:
    """Parameters of Experiments 1–4 (defaults: the paper's).

    Attributes:
        grid: targets per side of the square target grid (paper: 5).
        throws: throws per target and method (paper: 10).
        pool: candidates a planner samples per target before filtering (the live planner's 64).
        noise_levels: σ of the QD-with-noise sweep, share of the normalised policy range.
        ks: minimum hits k of SuccessesProportion(k, τ) (paper: 1…9).
        taus: hit radii τ, m (paper: 0, 0.1, …, 1.0).
        occlusion_rates: shares of the floor blocked (paper: 1 %…8 %).
        maps: random obstacle maps per occlusion rate (paper: 1,000).
        walls: random goal/wall positions of Experiment 3 (paper: 4).
        wall_k, wall_tau: Experiment 3's SuccessesProportion(k, τ) (paper: 3, 0.2 m).
        blocked_tau: Experiment 4's hit radius, m (a basket).
        blocked_samples: GPN samples of Experiment 4 (paper: 10).
        oracle_starts: policies Experiment 4's oracle refines in its search for any throw that
            clears the wall (beyond the paper; `blocked.oracle`).
        heldout: off-grid targets of Experiment 1's generalisation test in each of the dense
            and the sparse part of the landing area (beyond the paper).
        stack_throws: throws per grid target through each stack of the "real Baxter" column
            (paper: 3).
        stack_columns: the stacks thrown through (`STACK_COLUMNS`), the first the reference.
        seed: seeds every draw.
        workers: emulator processes.
    """

    grid: int = 5
    throws: int = 10
    pool: int = 64
    noise_levels: tuple[float, ...] = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1)
    ks: tuple[int, ...] = tuple(range(1, 10))
    taus: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(11))
    occlusion_rates: tuple[float, ...] = tuple(round(0.01 * i, 2) for i in range(1, 9))
    maps: int = 1000
    walls: int = 4
    wall_k: int = 3
    wall_tau: float = 0.2
    blocked_tau: float = 0.2
    blocked_samples: int = 10
    oracle_starts: int = 4000
    heldout: int = 12
    stack_throws: int = 3
    stack_columns: tuple[str, ...] = STACK_COLUMNS
    seed: int = 0
    workers: int = 2

    @classmethod
    def quick(cls, **overrides: Any) -> ExperimentSettings:
        """A reduced run for the test suite (a 2×2 grid, 3 throws, 20 maps, 1 wall, 400 oracle
        starts, 1 throw per target through 2 stacks)."""
        values: dict[str, Any] = dict(
            grid=2,
            throws=3,
            pool=8,
            noise_levels=(0.0, 0.05),
            ks=(1, 2, 3),
            taus=(0.0, 0.2, 0.5),
            occlusion_rates=(0.02, 0.08),
            maps=20,
            walls=1,
            wall_k=1,
            blocked_samples=4,
            oracle_starts=400,
            heldout=2,
            stack_throws=1,
            stack_columns=("emulator", "baxter+gap"),
        )
        values.update(overrides)
        return cls(**values)

    def __post_init__(self) -> None:
        problems = []
        for name in (
            "grid",
            "throws",
            "pool",
            "maps",
            "walls",
            "blocked_samples",
            "oracle_starts",
            "heldout",
            "stack_throws",
            "workers",
        ):
            if getattr(self, name) < 1:
                problems.append(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if self.pool < self.throws:
            problems.append(f"pool ({self.pool}) must be ≥ throws ({self.throws})")
        for k in (*self.ks, self.wall_k):
            if not 1 <= k <= self.throws:
                problems.append(f"k = {k} is impossible with {self.throws} throws per target")
        for tau in (*self.taus, self.wall_tau, self.blocked_tau):
            if not tau >= 0:
                problems.append(f"τ must be ≥ 0 m, got {tau}")
        for rate in self.occlusion_rates:
            if not 0 <= rate < 1:
                problems.append(f"occlusion rate must be in [0 %, 100 %), got {rate:.0%}")
        for sigma in self.noise_levels:
            if not sigma >= 0:
                problems.append(f"noise level must be ≥ 0, got {sigma}")
        if not (self.ks and self.taus and self.occlusion_rates and self.noise_levels):
            problems.append("ks, taus, occlusion rates and noise levels must not be empty")
        unknown = [c for c in self.stack_columns if c not in STACK_COLUMNS]
        if unknown or not self.stack_columns:
            problems.append(
                f"stack columns must be some of {', '.join(STACK_COLUMNS)}, got "
                f"{', '.join(self.stack_columns) or 'none'}"
            )
        if problems:
            raise SettingsError("; ".join(problems))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def key(self, *fields: str) -> str:
        """A short digest of the named fields (all when none): what a cached stage depends on."""
        data = self.to_dict()
        chosen = {f: data[f] for f in fields} if fields else data
        chosen.pop("workers", None)
        return hashlib.sha256(json.dumps(chosen, sort_keys=True).encode()).hexdigest()[:16]
