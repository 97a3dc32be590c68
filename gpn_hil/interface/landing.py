"""Landing events: what the tracker reports about a throw, and their wire form.

The tracker (`tracking.landing`) makes them; the planner judges attempts by them. Both sides
use this module, so neither depends on the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from gpn_hil.interface.messages import MessageError, header, message_type, seconds


class LandingOutcome(StrEnum):
    """How the tracker saw a throw end: on the floor, stopped above it, or not seen."""

    LANDED = "landed"
    BLOCKED = "blocked"
    NOT_OBSERVED = "not_observed"


@dataclass(frozen=True)
class LandingEvent:
    """What the tracker reports about one throw.

    Attributes:
        outcome: how the throw ended.
        point: (2,) landing (or blocking) point x, y, m; None if nothing was estimated.
        time: when it landed (or was blocked), s on the frames' clock; None if unknown.
        height: z where the flight ended, m (resting height if it landed).
        uncertainty_m: 1-σ horizontal uncertainty of `point`.
        observations: flight points the estimate rests on.
        final: False for an in-flight forecast.
        throw_id: the throw, when the source says.
    """

    outcome: LandingOutcome
    point: np.ndarray | None
    time: float | None
    height: float | None
    uncertainty_m: float
    observations: int
    final: bool
    throw_id: int = 0


def landing_to_msg(event: LandingEvent) -> Any:
    """gpn_hil_msgs/msg/LandingEvent."""
    point = event.point
    has_point = point is not None
    x, y = (float(point[0]), float(point[1])) if point is not None else (0.0, 0.0)
    return message_type("gpn_hil_msgs/msg/LandingEvent")(
        header=header(event.time if event.time is not None else 0.0),
        throw_id=event.throw_id,
        outcome=event.outcome,
        final=event.final,
        has_point=has_point,
        point=message_type("geometry_msgs/msg/Point")(x, y, event.height or 0.0),
        uncertainty=event.uncertainty_m,
        observations=event.observations,
    )


def landing_from_msg(msg: Any) -> LandingEvent:
    """A `LandingEvent`.

    Raises:
        MessageError: an unknown outcome or a non-finite point.
    """
    try:
        outcome = LandingOutcome(msg.outcome)
    except ValueError as exc:
        known = [o.value for o in LandingOutcome]
        raise MessageError(f"landing outcome {msg.outcome!r} is not one of {known}") from exc
    point = np.array([msg.point.x, msg.point.y]) if msg.has_point else None
    if point is not None and not np.isfinite(point).all():
        raise MessageError("landing point is not finite")
    when = seconds(msg.header.stamp)
    return LandingEvent(
        outcome,
        point,
        when if when > 0 else None,
        msg.point.z if outcome != LandingOutcome.NOT_OBSERVED else None,
        float(msg.uncertainty),
        msg.observations,
        msg.final,
        msg.throw_id,
    )
