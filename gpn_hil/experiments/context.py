"""What every experiment shares: the methods, the target grid, the emulator pool and a cache.

The cache makes a long run resumable: each stage (a method's executed pool of throws, an
experiment's executions) is written atomically to `<out>/cache/<stage>-<key>.npz` as soon as it
is done, where the key digests everything the stage depends on (settings, seed, model files).
A rerun with the same inputs loads finished stages instead of executing them again.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gpn_hil import shipped
from gpn_hil.compute import EngineSpec
from gpn_hil.experiments import refined_sampler
from gpn_hil.experiments.execution import Executor, Outcomes, PlanChecks
from gpn_hil.experiments.protocols import planner_choice
from gpn_hil.experiments.refined_sampler import RefinedSampler
from gpn_hil.experiments.settings import ExperimentSettings
from gpn_hil.files import sha256_of
from gpn_hil.learning.baselines import ConditionalKDE, RepertoireLookup
from gpn_hil.learning.episodes import save_npz
from gpn_hil.learning.generative import base as generative_base
from gpn_hil.learning.generative import load_sampler
from gpn_hil.learning.generative.base import LandingArea, PolicySampler
from gpn_hil.motion.obstacles import BoxObstacle, OcclusionSettings, occlusion_cells, robot_keep_out
from gpn_hil.planning import planner, refine, refine_kernels
from gpn_hil.robot import geometry, kinematics
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw import landing_projection, policy, sensitivity, torch_model, touchdown

# Methods sampled from a distribution, in the order they are reported. "GPN+R" is the GPN's
# samples refined onto the target, clear of known obstacles and of the robot's own body
# (`CandidateRefiner`'s defaults; the live planner leaves the body to python-fcl);
# "flow+P" the flow model's samples through the landing projection (guidance while sampling).
POOL_METHODS = ("QD", "GPN", "GPN+R", "flow", "flow+P")
REFINED, PROJECTED_FLOW = "GPN+R", "flow+P"
OCCLUSION_CELL, OCCLUSION_HEIGHT, OCCLUSION_MARGIN = 0.25, 0.25, 0.5
COMPUTE_SECONDS = "_compute_s"  # stored with each cached stage


def _code_digest(*modules) -> str:
    """16 hex digits of the modules' source files."""
    return hashlib.sha256(
        b"".join(Path(str(module.__file__)).read_bytes() for module in modules)
    ).hexdigest()[:16]


def sampler_digest(sampler: PolicySampler) -> str:
    """What a generative model's samples depend on beyond its checkpoint: the sampling code and
    its family's, and where it projects, the landing projection, the torch model it runs on
    (with the arm's kinematics and the policy's layout) and the touchdown points it aims at
    (`gpn_hil.throw.touchdown` and the robot geometry behind them). The robot's model and
    configuration are every stage's input, the emulator's too: a change there needs the cache
    cleared."""
    modules = [generative_base, sys.modules[type(sampler).__module__]]
    if sampler.project:
        modules += [landing_projection, torch_model, kinematics, policy, touchdown, geometry]
    return _code_digest(*modules)


def target_grid(landing: np.ndarray, size: int) -> np.ndarray:
    """(size², 2) floor targets over the repertoire's landing area.

    A size × size grid over the 5th–95th percentile box of the landing points (x-major); a grid
    point in a cell the repertoire never reaches (e.g. the ring around the robot) is moved to
    the nearest landing point, so no method is asked to extrapolate.
    """
    landing = landing[np.isfinite(landing).all(axis=1)]
    low, high = np.percentile(landing, 5, axis=0), np.percentile(landing, 95, axis=0)
    xs, ys = np.linspace(low[0], high[0], size), np.linspace(low[1], high[1], size)
    if size == 1:
        xs, ys = np.array([(low[0] + high[0]) / 2]), np.array([(low[1] + high[1]) / 2])
    grid = np.array([[x, y] for x in xs for y in ys])
    for i in np.flatnonzero(LandingArea.of(landing).outside(grid)):
        grid[i] = landing[np.argmin(np.linalg.norm(landing - grid[i], axis=1))]
    return grid


@dataclass
class Pool:
    """A method's candidates for every target, checked and executed without obstacles.

    Attributes:
        policies: (T, P, 15). checks, outcomes: T·P rows, target-major.
    """

    policies: np.ndarray
    checks: PlanChecks
    outcomes: Outcomes

    @property
    def shape(self) -> tuple[int, int]:
        return self.policies.shape[:2]

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "policies": self.policies,
            **self.checks.to_arrays("checks_"),
            **self.outcomes.to_arrays("outcomes_"),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Pool:
        return cls(
            arrays["policies"],
            PlanChecks.from_arrays(arrays, "checks_"),
            Outcomes.from_arrays(arrays, "outcomes_"),
        )


@dataclass
class Context:
    """Shared inputs of one run of the experiments.

    Args:
        settings: the experiments' parameters.
        out: the report folder (the cache lives in `out/cache`).
        repertoire, gpn, flow: the shipped data and models unless given.
        progress: progress bars.
        engine: where the emulator workers run, a key of `gpn_hil.compute.ENGINES`; the
            results are the same on every engine.
        address: the Ray cluster to join (None: a Ray started here); ray only.
    """

    settings: ExperimentSettings
    out: Path
    repertoire: Path = shipped.REPERTOIRE
    gpn: Path = shipped.GPN_FEASIBLE
    flow: Path = shipped.FLOW
    progress: bool = True
    engine: str = "local"
    address: str | None = None
    model: BaxterModel = field(default_factory=BaxterModel)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        with np.load(self.repertoire) as data:
            self.policies, self.landing = data["policies"], data["landing"]
        self.targets = target_grid(self.landing, self.settings.grid)
        self.samplers: dict[str, RepertoireLookup | ConditionalKDE | PolicySampler] = {
            "QD": RepertoireLookup(self.policies, self.landing, self.model),
            "GPN": load_sampler(self.gpn),
            "flow": load_sampler(self.flow),
            PROJECTED_FLOW: load_sampler(self.flow, project=True),
            "KDE": ConditionalKDE(self.policies, self.landing, self.model),
        }
        self.refined = RefinedSampler(self.samplers["GPN"], self.model)
        self.inputs = {
            name: sha256_of(path)[:16]
            for name, path in (
                ("repertoire", self.repertoire),
                ("gpn", self.gpn),
                ("flow", self.flow),
            )
        }
        # What a refined method's results depend on beyond the inputs: the code of the refiner,
        # its compiled kernels and its touchdown points, of the geometry module its body
        # proxies are built with, of the sampler that refines the GPN's draws and of the
        # planner that refines for the live retry loop, so that a change to any of them is
        # recomputed (the robot's URDF is the emulator's too).
        self.refiner_digest = _code_digest(
            refine, refine_kernels, touchdown, geometry, refined_sampler, planner
        )
        # And a robust planner's order (Experiment 1r's robust column).
        self.sensitivity_digest = _code_digest(sensitivity)
        self.sampler_digests = {
            name: sampler_digest(sampler)
            for name, sampler in self.samplers.items()
            if isinstance(sampler, PolicySampler)
        }
        self.occlusion_area = self._occlusion_area()
        self.cells = occlusion_cells(self.occlusion(0.0))
        self._executor: Executor | None = None
        self._pools: dict[str, Pool] = {}
        # Seconds each stage took to compute (also when loaded from the cache), and which
        # stages this run loaded instead of computing.
        self.stage_seconds: dict[str, float] = {}
        self.cached_stages: list[str] = []

    def _occlusion_area(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The floor an occlusion map covers: the targets' box and a margin, on the cell grid."""
        low = np.floor((self.targets.min(0) - OCCLUSION_MARGIN) / OCCLUSION_CELL) * OCCLUSION_CELL
        high = np.ceil((self.targets.max(0) + OCCLUSION_MARGIN) / OCCLUSION_CELL) * OCCLUSION_CELL
        return (float(low[0]), float(high[0])), (float(low[1]), float(high[1]))

    def occlusion(self, rate: float) -> OcclusionSettings:
        """Occlusion-map settings at `rate` over this run's floor area."""
        low, high = robot_keep_out(self.model)
        return OcclusionSettings(
            rate=rate,
            area=self.occlusion_area,
            cell=OCCLUSION_CELL,
            height=OCCLUSION_HEIGHT,
            keep_out=(tuple(low), tuple(high)),
        )

    @property
    def executor(self) -> Executor:
        if self._executor is None:
            spec = EngineSpec(self.engine, self.settings.workers, self.address)
            self._executor = Executor(spec, self.cells, self.progress)
        return self._executor

    def close(self) -> None:
        if self._executor is not None:
            self._executor.close()
            self._executor = None

    def method_inputs(self, method: str) -> str:
        """The method's name for a stage key, with the digests of the code its samples
        depend on: a generative model's sampler, and for `REFINED` the refiner's too."""
        if method == REFINED:
            return f"{method}@{self.sampler_digests['GPN']}@{self.refiner_digest}"
        if method in self.sampler_digests:
            return f"{method}@{self.sampler_digests[method]}"
        return method

    def key(self, *fields: str, extra: object = None) -> str:
        """Digest of the named settings, the input files and `extra`."""
        text = json.dumps(
            [self.settings.key(*fields), self.inputs, self.occlusion_area, extra], sort_keys=True
        )
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def cached(
        self, stage: str, key: str, compute: Callable[[], dict[str, np.ndarray]]
    ) -> dict[str, np.ndarray]:
        """Arrays of a stage: loaded if this key was finished before, else computed and saved."""
        path = self.out / "cache" / f"{stage}-{key}.npz"
        if path.exists():
            with np.load(path) as data:
                arrays = {name: data[name] for name in data.files}
            self.stage_seconds[stage] = float(arrays.pop(COMPUTE_SECONDS, np.nan))
            self.cached_stages.append(stage)
            return arrays
        began = time.perf_counter()
        arrays = compute()
        self.stage_seconds[stage] = time.perf_counter() - began
        save_npz(path, **arrays, **{COMPUTE_SECONDS: np.array(self.stage_seconds[stage])})
        return arrays

    def draw(
        self,
        method: str,
        targets: np.ndarray,
        n: int,
        seed_offset: int = 0,
        obstacles: tuple[BoxObstacle, ...] = (),
    ) -> np.ndarray:
        """(T, n, 15) policies of a sampling method for (T, 2) targets (seeded); `REFINED`
        refines 2n of the GPN's (same seed) onto the targets, clear of the known `obstacles`,
        and gives first those its proxies pass (`RefinedSampler`)."""
        seed = self.settings.seed * 1000 + seed_offset
        if method == REFINED:
            return self.refined.sample(targets, n, seed=seed, obstacles=obstacles).policies
        return self.samplers[method].sample(targets, n, seed=seed).policies

    def executed_pool(
        self,
        stage: str,
        key: str,
        draw: Callable[[], np.ndarray],
        obstacles: tuple[BoxObstacle, ...] = (),
    ) -> Pool:
        """Draw (T, P, 15) policies, check and execute them all with `obstacles` (cached)."""

        def compute() -> dict[str, np.ndarray]:
            policies = draw()
            checks = self.executor.check(policies, obstacles, label=f"{stage} plans")
            outcomes = self.executor.execute(policies, obstacles, label=f"{stage} throws")
            return Pool(policies, checks, outcomes).to_arrays()

        return Pool.from_arrays(self.cached(stage, key, compute))

    def pool(self, method: str) -> Pool:
        """The method's pool at every grid target, no obstacles (Experiments 1 and 2 share it)."""
        if method not in self._pools:
            self._pools[method] = self.executed_pool(
                f"pool-{method}",
                self.key("grid", "pool", "seed", extra=self.method_inputs(method)),
                lambda: self.draw(method, self.targets, self.settings.pool),
            )
        return self._pools[method]

    def planner_pick(
        self, pool: np.ndarray, target: np.ndarray, n: int, obstacles: tuple[BoxObstacle, ...]
    ) -> np.ndarray:
        """The (≤ n, 15) candidates of a (P, 15) pool that the live planner would send to
        `target` knowing `obstacles` (`protocols.PLANNER`)."""
        check = self.executor.check(pool, obstacles)
        error = np.linalg.norm(check.predicted - target, axis=-1)
        return pool[planner_choice(error[None], (check.executable & check.free)[None], n)[0]]
