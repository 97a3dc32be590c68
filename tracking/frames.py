"""Mocap frames as the tracker consumes them, whichever system produced them.

The emulated cameras, a NatNet stream from Motive and the zenoh topic all carry the same content:
a frame number, the capture (mid-exposure) timestamp, and the labelled markers with position,
residual and NatNet's marker flags. On zenoh it is `gpn_hil_msgs/msg/MocapFrame` (CDR), see
`gpn_hil.interface.messages`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BALL_MARKER_ID = 1
BALL_LABEL = "ball"

# NatNet labelled-marker parameter bits (NatNet SDK: sMarker.params).
FLAG_OCCLUDED = 0x01
FLAG_POINT_CLOUD_SOLVED = 0x02
FLAG_MODEL_SOLVED = 0x04


@dataclass(frozen=True)
class Marker:
    """One labelled marker in a frame.

    Attributes:
        id: marker id (NatNet: model id << 16 | marker id).
        label: its name ('ball' for the thrown ball).
        position: (3,) world frame, m.
        residual: mean ray distance of its reconstruction, m.
        flags: NatNet marker flags (FLAG_*).
        rays: how many camera rays reconstructed it (0 if the source does not say).
    """

    id: int
    label: str
    position: np.ndarray
    residual: float
    flags: int = FLAG_POINT_CLOUD_SOLVED
    rays: int = 0


@dataclass(frozen=True)
class MocapFrame:
    """One reconstructed frame.

    Attributes:
        frame_number: increasing frame counter of the mocap system.
        capture_time: mid-exposure time on the source's clock, s.
        markers: the labelled markers reconstructed in this frame (may be empty).
        delivery_time: when the frame reached its consumer, s (same clock); the emulation sets
            it from latency and jitter, a live source from the receive time.
        throw_id: which throw the frame belongs to, when the source knows (emulator), else 0.
    """

    frame_number: int
    capture_time: float
    markers: tuple[Marker, ...]
    delivery_time: float
    throw_id: int = 0

    def ball(self) -> Marker | None:
        """The ball's marker, if this frame has one."""
        for marker in self.markers:
            if marker.label == BALL_LABEL:
                return marker
        return None
