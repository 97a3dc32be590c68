"""Landing events: what the tracker reports about a throw, and their wire form.

The tracker (`tracking.landing`) makes them; the planner judges attempts by them. Both sides
use this module, so neither depends on the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpn_hil.interface.messages import MessageError, header, message_type, seconds

LANDED, BLOCKED, NOT_OBSERVED = "landed", "blocked", "not_observed"
_OUTCOMES = (LANDED, BLOCKED, NOT_OBSERVED)


@dataclass(frozen=True)
class LandingEvent:
    """What the tracker reports about one throw.

    Attributes:
        outcome: LANDED, BLOCKED or NOT_OBSERVED.
        point: (2,) landing (or blocking) point x, y, m; None if nothing was estimated.
        time: when it landed (or was blocked), s on the frames' clock; None if unknown.
        height: z where the flight ended, m (resting height if it landed).
        uncertainty_m: 1-σ horizontal uncertainty of `point`.
        observations: flight points the estimate rests on.
        final: False for an in-flight forecast.
        throw_id: the throw, when the source says.
    """

    outcome: str
    point: np.ndarray | None
    time: float | None
    height: float | None
    uncertainty_m: float
    observations: int
    final: bool
    throw_id: int = 0


def landing_to_msg(event: LandingEvent):
    """gpn_hil_msgs/msg/LandingEvent."""
    has_point = event.point is not None
    x, y = (float(event.point[0]), float(event.point[1])) if has_point else (0.0, 0.0)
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


def landing_from_msg(msg) -> LandingEvent:
    """A `LandingEvent`.

    Raises:
        MessageError: an unknown outcome or a non-finite point.
    """
    if msg.outcome not in _OUTCOMES:
        raise MessageError(f"landing outcome {msg.outcome!r} is not one of {_OUTCOMES}")
    point = np.array([msg.point.x, msg.point.y]) if msg.has_point else None
    if point is not None and not np.isfinite(point).all():
        raise MessageError("landing point is not finite")
    when = seconds(msg.header.stamp)
    return LandingEvent(
        msg.outcome,
        point,
        when if when > 0 else None,
        msg.point.z if msg.outcome != NOT_OBSERVED else None,
        float(msg.uncertainty),
        msg.observations,
        msg.final,
        msg.throw_id,
    )
