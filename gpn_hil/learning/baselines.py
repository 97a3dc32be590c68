"""The paper's baselines behind the same "n policies for target c" interface as the GPN.

- `RepertoireLookup` (IV.A): the n repertoire throws whose recorded landing is nearest c,
  optionally with Gaussian noise (σ as a share of each joint's range, in the normalised policy
  space, clipped to the limits), as in the paper's QD-with-noise sweep.
- `BayesOptSearch` (IV.D): Bayesian optimisation from the best QD throw, a trial budget per
  target, each trial executed (`bayesian-optimization`, GP with UCB).
- `ConditionalKDE` (IV.D): a kernel density estimate of p(π | c) over the repertoire. A sample
  picks a repertoire throw with weight exp(−‖c − cᵢ‖² / 2h²) and perturbs its policy with a
  Gaussian kernel (Scott's bandwidth in the normalised policy space), clipped to the limits.

Both return `gpn_hil.learning.generative.base.Samples`; the expected landing is the recorded one
for an unperturbed lookup and the forward model's prediction otherwise. Both flag conditions outside
the repertoire's landing area, like the generative models.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from gpn_hil.learning.generative.base import LandingArea, Normalizer, Samples, checked_conditions
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import policy_lower_upper


class _RepertoireSampler:
    def __init__(self, policies: np.ndarray, landing: np.ndarray, model: BaxterModel) -> None:
        landed = np.isfinite(landing).all(axis=1)
        self.policies, self.landing = np.asarray(policies, float)[landed], landing[landed]
        low, high = policy_lower_upper(model)
        self.normalizer = Normalizer(low, high, self.landing.min(0), self.landing.max(0))
        self.area = LandingArea.of(self.landing)
        self.forward = ForwardModel(model)

    def is_extrapolation(self, conditions: np.ndarray) -> np.ndarray:
        """(M,) whether each (M, 2) condition lies outside the repertoire's landing area."""
        return self.area.outside(np.atleast_2d(conditions))

    def _perturbed(
        self, policies: np.ndarray, sigma: float | np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        unit = self.normalizer.policy_to_unit(policies)
        return self.normalizer.policy_from_unit(
            np.clip(unit + rng.normal(size=unit.shape) * sigma, -1, 1)
        )

    def _samples(
        self, conditions: np.ndarray, policies: np.ndarray, landing: npt.ArrayLike | None = None
    ) -> Samples:
        m, n = policies.shape[:2]
        if landing is None:
            landing = self.forward.predict(policies.reshape(-1, 15), validate=False).landing
        return Samples(
            policies, np.asarray(landing).reshape(m, n, 2), self.is_extrapolation(conditions)
        )


class RepertoireLookup(_RepertoireSampler):
    """Nearest repertoire throws to each condition (paper IV.A).

    Args:
        policies: (N, 15) repertoire policies. landing: (N, 2) their landing points, m.
        model: the Baxter model (limits, forward model).
        noise: σ of the Gaussian noise, as a share of the normalised policy range (0: none).
    """

    def __init__(
        self, policies: np.ndarray, landing: np.ndarray, model: BaxterModel, noise: float = 0.0
    ) -> None:
        super().__init__(policies, landing, model)
        if noise < 0:
            raise ValueError(f"noise must be ≥ 0, got {noise}")
        self.noise = noise

    def sample(self, conditions: npt.ArrayLike, n: int, seed: int | None = None) -> Samples:
        """The n nearest throws per condition (perturbed by `noise`)."""
        conditions = checked_conditions(conditions, n)
        if n > len(self.policies):
            raise ValueError(f"n = {n} exceeds the {len(self.policies)} repertoire throws")
        distance = np.linalg.norm(self.landing[None] - conditions[:, None], axis=-1)
        nearest = np.argsort(distance, axis=1, kind="stable")[:, :n]
        policies = self.policies[nearest]
        if self.noise == 0:
            return self._samples(conditions, policies, self.landing[nearest])
        rng = np.random.default_rng(seed)
        return self._samples(conditions, self._perturbed(policies, self.noise, rng))


class ConditionalKDE(_RepertoireSampler):
    """A kernel density estimate of p(π | c) over the repertoire (paper IV.D).

    Args:
        policies, landing, model: as `RepertoireLookup`.
        condition_bandwidth: h, m (how far a repertoire throw's landing may be from c).
        bandwidth_scale: multiplies Scott's bandwidth of the policy kernel. Scott's rule is
            broad in 15-D (about 0.2 of each joint's normalised range here), so its draws land
            a median 1 m from c; 0.25 brings that to about 0.13 m (shipped repertoire).
    """

    def __init__(
        self,
        policies: np.ndarray,
        landing: np.ndarray,
        model: BaxterModel,
        condition_bandwidth: float = 0.05,
        bandwidth_scale: float = 1.0,
    ) -> None:
        super().__init__(policies, landing, model)
        if condition_bandwidth <= 0 or bandwidth_scale <= 0:
            raise ValueError(
                f"bandwidths must be > 0, got {condition_bandwidth} and scale {bandwidth_scale}"
            )
        self.h = condition_bandwidth
        unit = self.normalizer.policy_to_unit(self.policies)
        # Scott's rule for the 15-D policy kernel, scaled.
        self.policy_bandwidth = bandwidth_scale * unit.std(axis=0) * len(unit) ** (-1 / (15 + 4))

    def sample(self, conditions: npt.ArrayLike, n: int, seed: int | None = None) -> Samples:
        """n draws per condition."""
        conditions = checked_conditions(conditions, n)
        rng = np.random.default_rng(seed)
        chosen = []
        for c in conditions:
            distance2 = ((self.landing - c) ** 2).sum(axis=1)
            weights = np.exp(-(distance2 - distance2.min()) / (2 * self.h**2))
            chosen.append(rng.choice(len(self.policies), size=n, p=weights / weights.sum()))
        policies = self._perturbed(self.policies[np.array(chosen)], self.policy_bandwidth, rng)
        return self._samples(conditions, policies)


class BayesOptSearch:
    """Bayesian optimisation from the best QD throw, with a trial budget (paper IV.D).

    For a target c it starts at the repertoire throw that lands nearest c (lookup), then asks the
    `bayesian-optimization` library (GP, upper confidence bound) for trials inside a box of
    ±`box` of each joint's normalised range around it, maximising −‖landing − c‖. Each trial is
    executed by `evaluate` (the emulator in the experiments; a real robot would do). `sample(c,
    n)` returns the n trials (the first is the QD throw itself) with their *observed* landings.

    Args:
        lookup: a `RepertoireLookup` of the repertoire.
        evaluate: policy (15,) → observed landing (2,), or None if the throw did not land.
        box: half-width of the search box, share of the normalised range. Landing is sensitive:
            at 0.1 the trials land 0.2–0.6 m off. At 0.02, on 4 targets 5 cm from a recorded
            landing, the best of the 9 later emulator trials beat the QD throw on 2 (2.7 → 0.4
            cm; 0.4 → 0.3 cm) and did worse on 2, where the QD throw was already within 6 mm.
    """

    def __init__(
        self,
        lookup: RepertoireLookup,
        evaluate: Callable[[np.ndarray], npt.ArrayLike | None],
        box: float = 0.02,
    ) -> None:
        if not 0 < box <= 1:
            raise ValueError(f"box must be in (0, 1], got {box}")
        self.lookup, self.evaluate, self.box = lookup, evaluate, box

    def is_extrapolation(self, conditions: np.ndarray) -> np.ndarray:
        return self.lookup.is_extrapolation(conditions)

    def sample(self, conditions: npt.ArrayLike, n: int = 10, seed: int | None = None) -> Samples:
        """n trials per condition (the budget), in the order they were tried."""
        from bayes_opt import BayesianOptimization, acquisition

        conditions = checked_conditions(conditions, n)
        normalizer = self.lookup.normalizer
        all_policies, all_landing = [], []
        for c in conditions:
            start = normalizer.policy_to_unit(self.lookup.sample(c, 1).policies[0, 0])
            bounds = {
                f"p{i}": (max(-1.0, v - self.box), min(1.0, v + self.box))
                for i, v in enumerate(start)
            }
            optimizer = BayesianOptimization(
                f=None,
                pbounds=bounds,
                acquisition_function=acquisition.UpperConfidenceBound(kappa=2.5),
                random_state=seed,
                verbose=0,
                allow_duplicate_points=True,
            )
            trial: dict[str, float | np.ndarray] = {f"p{i}": float(v) for i, v in enumerate(start)}
            policies, landings = [], []
            for _ in range(n):
                unit = np.array([trial[f"p{i}"] for i in range(15)])
                policy = normalizer.policy_from_unit(unit)
                landed = self.evaluate(policy)
                error = 10.0 if landed is None else float(np.linalg.norm(np.asarray(landed) - c))
                optimizer.register(params=trial, target=-error)
                policies.append(policy)
                landings.append(np.full(2, np.nan) if landed is None else np.asarray(landed, float))
                trial = optimizer.suggest()
            all_policies.append(policies)
            all_landing.append(landings)
        return Samples(
            np.array(all_policies), np.array(all_landing), self.is_extrapolation(conditions)
        )
