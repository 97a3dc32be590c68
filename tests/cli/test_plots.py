"""The request PNG: every attempt where it ended, by outcome, and a view zoomed on them."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from gpn_hil.cli.plots import attempts_figure
from gpn_hil.interface.requests import (
    Attempt,
    AttemptOutcome,
    EvidenceReport,
    InferredRegion,
    RequestResult,
    RequestStatus,
)
from gpn_hil.motion.obstacles import BoxObstacle, ObstacleMap

TARGET = np.array([1.2, -1.0])
COLLISION = "robot-obstacle: robot/r_gripper_r_finger touched obstacle/wall at 0.687 s"


def _attempt(number, outcome, observed=None, predicted=(1.2, -1.0), error=None, reason=""):
    return Attempt(number, number, [1.2, -1.0], None, predicted, observed, error, outcome, reason)


def _texts(figure) -> list[str]:
    return [text.get_text() for text in figure.axes[0].texts]


def test_every_outcome_is_drawn_where_it_ended_with_its_label() -> None:
    attempts = [
        _attempt(1, AttemptOutcome.ROBOT_COLLISION, predicted=(1.18, -0.97), reason=COLLISION),
        _attempt(
            2,
            AttemptOutcome.BALL_BLOCKED,
            (0.91, -1.09, 0.93),
            error=0.30,
            reason="stopped at 0.93 m height",
        ),
        _attempt(3, AttemptOutcome.MISS, (1.35, -1.05), error=0.158),
        _attempt(4, AttemptOutcome.NOT_OBSERVED, predicted=(1.21, -1.01)),
        _attempt(5, AttemptOutcome.HIT, (1.201, -1.0), error=0.001),
    ]
    region = InferredRegion(
        "collision-1", AttemptOutcome.ROBOT_COLLISION, "r", 1, 1, (0.83, -0.90, 1.04), "contact"
    )
    box = BoxObstacle("collision-1", (0.83, -0.9, 0.9), (0.1, 0.1, 0.15))
    evidence = EvidenceReport("r", 5, ObstacleMap((box,)), (region,))
    result = RequestResult("r", RequestStatus.HIT, 5, 5)
    figure = attempts_figure(TARGET, 0.1, attempts, evidence=evidence, result=result)
    try:
        texts = _texts(figure)
        for label in (
            "1 collision (r_gripper_r_finger)",
            "2 blocked at 0.93 m",
            "3 miss",
            "4 not observed (predicted)",
            "5 hit",
        ):
            assert label in texts, texts
        title = figure.axes[0].get_title()
        assert "hit on attempt 5 of 5" in title and "0.1 cm off" in title
        # The collision is drawn at the place the evidence gives, not the predicted landing.
        drawn = {
            tuple(np.round(line.get_xydata()[0], 3))
            for line in figure.axes[0].lines
            if len(line.get_xydata())
        }
        assert (0.83, -0.9) in drawn and (1.18, -0.97) not in drawn
    finally:
        plt.close(figure)


def test_the_view_is_zoomed_on_what_happened() -> None:
    misses = [
        _attempt(
            n, AttemptOutcome.MISS, (1.2 + 0.02 * np.cos(n), -1.0 + 0.02 * np.sin(n)), error=0.021
        )
        for n in range(1, 11)
    ]
    figure = attempts_figure(TARGET, 0.01, misses)
    try:
        axes = figure.axes[0]
        (x0, x1), (y0, y1) = axes.get_xlim(), axes.get_ylim()
        assert x1 - x0 < 0.5 and y1 - y0 < 0.5  # ten misses at τ = 1 cm are not one blob
        assert x0 < 1.18 and x1 > 1.22 and y0 < -1.02 and y1 > -0.98
        assert "10 attempts, the last: miss, 2.1 cm off" in axes.get_title()
        # The robot is off this picture; the picture says which way it is.
        assert any("Baxter at (0, 0)" in text for text in _texts(figure))
    finally:
        plt.close(figure)
