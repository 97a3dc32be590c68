"""Tracking data to and from its wire messages (`gpn_hil.interface.messages`), with validation.

`*_from_msg` raise `MessageError` for content that decodes but cannot be right (wrong array
lengths, NaN, times that do not increase), so a daemon can count and drop it like a frame that
does not decode at all.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np

from gpn_hil.interface.messages import MessageError, header, message_type, seconds
from tracking.frames import Marker, MocapFrame
from tracking.ground_truth import GroundTruth


def frame_to_msg(frame: MocapFrame) -> Any:
    """gpn_hil_msgs/msg/MocapFrame."""
    point, marker = (
        message_type("geometry_msgs/msg/Point"),
        message_type("gpn_hil_msgs/msg/LabeledMarker"),
    )
    return message_type("gpn_hil_msgs/msg/MocapFrame")(
        header=header(frame.capture_time),
        frame_number=frame.frame_number,
        throw_id=frame.throw_id,
        markers=[
            marker(
                id=m.id,
                label=m.label,
                position=point(*np.asarray(m.position, float).tolist()),
                residual=m.residual,
                flags=m.flags,
                rays=m.rays,
            )
            for m in frame.markers
        ],
    )


def frame_from_msg(msg: Any) -> MocapFrame:
    """A `MocapFrame` (delivered now). NaN positions are kept: the tracker counts and drops
    such frames itself, as it does for any other source."""
    markers = tuple(
        Marker(
            m.id,
            m.label,
            np.array([m.position.x, m.position.y, m.position.z]),
            float(m.residual),
            m.flags,
            m.rays,
        )
        for m in msg.markers
    )
    return MocapFrame(
        msg.frame_number, seconds(msg.header.stamp), markers, time.time(), msg.throw_id
    )


def ground_truth_to_msgs(truth: GroundTruth, batch_s: float = 0.01) -> list:
    """gpn_hil_msgs/msg/BallGroundTruth messages, one per `batch_s` of samples."""
    kind = message_type("gpn_hil_msgs/msg/BallGroundTruth")
    edges = np.searchsorted(truth.times, np.arange(truth.times[0], truth.times[-1], batch_s))
    edges = np.unique(np.append(edges, len(truth.times)))
    messages = []
    for start, end in itertools.pairwise(edges):
        messages.append(
            kind(
                header=header(float(truth.times[start])),
                throw_id=truth.throw_id,
                times=truth.times[start:end].astype(np.float64),
                ball_positions=truth.ball[start:end].ravel().astype(np.float64),
                arm_positions=truth.arm[start:end].ravel().astype(np.float64),
                phases=truth.phase[start:end].astype(np.uint8),
            )
        )
    return messages


def ground_truth_from_msg(msg: Any) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The batch of samples in one message: throw id, times (n,), ball (n, 3), arm (n, 7),
    phases (n,).

    Raises:
        MessageError: lengths that disagree, non-finite values, or times that do not increase.
    """
    times = np.asarray(msg.times, float)
    n = len(times)
    ball = np.asarray(msg.ball_positions, float)
    arm = np.asarray(msg.arm_positions, float)
    phases = np.asarray(msg.phases, int)
    if n == 0 or ball.size != 3 * n or arm.size != 7 * n or phases.size != n:
        raise MessageError(
            f"ground truth with {n} times needs {3 * n} ball, {7 * n} arm values and {n} phases; "
            f"got {ball.size}, {arm.size}, {phases.size}"
        )
    if not (np.isfinite(times).all() and np.isfinite(ball).all() and np.isfinite(arm).all()):
        raise MessageError("ground truth contains NaN or infinite values")
    if n > 1 and not (np.diff(times) > 0).all():
        raise MessageError("ground-truth times do not increase")
    return msg.throw_id, times, ball.reshape(n, 3), arm.reshape(n, 7), phases
