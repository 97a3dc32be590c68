"""Any sampler's candidates refined onto their condition: the experiments' "GPN + refinement".

The live planner refines its candidates (`CandidatePlanner(refine=True)`); the experiments'
methods are samplers of n policies per target. `RefinedSampler` puts the one in the shape of the
other, so that a model's samples with the refinement are measured exactly as the raw samples are
(same targets, seeds, executions and protocols).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from gpn_hil.learning.generative.base import Samples, checked_conditions
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.robot.baxter import BaxterModel


class ConditionalSampler(Protocol):
    """What is refined: n policies for each of M landing points, as every method has."""

    def sample(self, conditions: np.ndarray, n: int, seed: int | None = None) -> Samples: ...


class RefinedSampler:
    """Samples of `sampler`, each refined onto its condition by `CandidateRefiner` (beside it
    where a ball cannot touch down on it clear of the robot's pedestal).

    Args:
        sampler: the model (or baseline) whose samples are refined.
        model: the Baxter model. refiner: the refiner (default: `CandidateRefiner(model)`).
    """

    def __init__(
        self,
        sampler: ConditionalSampler,
        model: BaxterModel,
        refiner: CandidateRefiner | None = None,
    ) -> None:
        self.sampler = sampler
        self.refiner = refiner or CandidateRefiner(model)

    def sample(
        self,
        conditions: npt.ArrayLike,
        n: int,
        seed: int | None = None,
        obstacles: tuple[BoxObstacle, ...] = (),
    ) -> Samples:
        """n refined policies per condition.

        Args:
            conditions: (2,) or (M, 2) landing points, m. n: samples per condition.
            seed: the sampler's seed. obstacles: known boxes the refinement steers clear of.

        Returns:
            `Samples` (M, n): the refined policies and their forward-model landings.
        """
        conditions = checked_conditions(conditions, n)
        raw = self.sampler.sample(conditions, n, seed=seed)
        refined = [
            self.refiner.refine(policies, target, obstacles)
            for policies, target in zip(raw.policies, conditions, strict=True)
        ]
        return Samples(
            np.stack([r.policies for r in refined]),
            np.stack([r.landing for r in refined]),
            raw.extrapolated,
        )
