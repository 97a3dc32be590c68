"""The pybullet emulator as an `ArmDriver` backend, and the ground truth it alone can publish.

A throw runs `BaxterEmulator.execute` with a step monitor that (1) keeps the joint state the
server streams up to date, (2) asks the server's monitor (e-stop, watchdog) at the control rate,
and (3) collects the ball's true position for the tracker, published in 10 ms batches on
emulator/ground_truth. In real-time mode the simulation is paced to the wall clock, so the batches
go out as the throw happens.

After a throw the emulated arm is put back at the start pose, where the next throw begins (a real
arm would drive there; the emulator resets, as its world is restored for every throw). The
ground-truth clock is the wall clock at the start of the throw plus simulated time, never going
back from one throw to the next (in fast mode it runs ahead of the wall clock).

With a reality gap in its config (`EmulatorDriverConfig.reality_gap`) the emulated arm releases
late, tracks its joint velocities at release with an error, lets the ball slip, flies it with
air drag and carries calibration offsets (`robot_emulator.reality_gap`); the driver logs which
gap it runs at start-up. The ground truth is then the perturbed ball, as a real arm's would be.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gpn_hil.interface import messages
from gpn_hil.interface.arm import (
    ArmDriver,
    CommandRejectedError,
    ExecutionOutcome,
    ExecutionReport,
    Monitor,
)
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import BaxterModel
from robot_emulator.reality_gap import RealityGap, log_gap
from robot_emulator.world import BaxterEmulator, EmulatorConfig

logger = logging.getLogger(__name__)

_BATCH_S = 0.01  # ground truth goes out in batches of this many seconds
_SAMPLE_S = 0.001  # the physics step
_REST_S = 0.3  # how long the ball is shown at rest after the throw


@dataclass(frozen=True)
class EmulatorDriverConfig:
    """Settings of the emulator backend (`gpn-hil-driver --config FILE`; `--fast` sets realtime
    false).

    Attributes:
        realtime: pace the simulation to the wall clock (False: as fast as it runs).
        ground_truth: publish the ball's true position on emulator/ground_truth for the tracker.
        reality_gap: the emulator's `RealityGap` (off by default). In the JSON file: false, true
            or "baxter" (the preset), or an object of its fields, e.g. {"seed": 3} (the preset
            with seed 3) or {"seed": 3, "drag": false}; see `RealityGap.from_config`.
    """

    realtime: bool = True
    ground_truth: bool = True
    reality_gap: RealityGap = field(default_factory=RealityGap)

    def __post_init__(self) -> None:
        for name in ("realtime", "ground_truth"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        object.__setattr__(self, "reality_gap", RealityGap.from_config(self.reality_gap))


class EmulatorDriver(ArmDriver):
    """Baxter's right arm in the pybullet emulator.

    Args:
        model: the Baxter model.
        session: the zenoh session the ground truth goes out on (None: not sent).
        config: the backend's settings.
    """

    backend = "emulator"

    def __init__(
        self,
        model: BaxterModel,
        session: Any = None,
        config: EmulatorDriverConfig | None = None,
    ) -> None:
        super().__init__(model)
        self.config = config or EmulatorDriverConfig()
        self.realtime = self.config.realtime
        self.publish_ground_truth: Callable[[bytes], None] | None = None
        if session is not None and self.config.ground_truth:
            self.publish_ground_truth = session.declare_publisher(messages.GROUND_TRUTH_KEY).put
        self.emulator: BaxterEmulator | None = None
        self._lock = threading.Lock()
        self._state = (time.time(), model.start_pose.copy(), np.zeros(7))
        self._stop = threading.Event()
        self._executing = False
        self._clock = 0.0

    def connect(self) -> None:
        gap = self.config.reality_gap
        self.emulator = BaxterEmulator(
            EmulatorConfig(realtime=self.realtime, reality_gap=gap), self.model
        )
        log_gap(logger, gap, self.emulator.gap)

    def _connected(self) -> BaxterEmulator:
        if self.emulator is None:
            raise RuntimeError("the emulator driver is not connected: call connect() first")
        return self.emulator

    def joint_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        with self._lock:
            stamp, q, qd = self._state
        if not self._executing:
            stamp = time.time()  # at rest: the state holds now
        return stamp, q, qd

    def stop(self) -> None:
        self._stop.set()

    def set_obstacles(self, boxes: tuple) -> bool:
        self._connected().set_obstacles(list(boxes))
        return True

    def check(self, trajectory: JointTrajectory, release_time: float) -> None:
        # The emulated throw starts from the start pose exactly (to 1e-3 rad), where the shared
        # check allows 0.05 rad of a real arm's settling.
        try:
            self._connected().check_trajectory(trajectory, release_time)
        except ValueError as exc:
            raise CommandRejectedError(str(exc)) from exc

    def execute(
        self, throw_id: int, trajectory: JointTrajectory, release_time: float, monitor: Monitor
    ) -> ExecutionReport:
        self._stop.clear()
        # The clock never goes back: in real time it is the wall clock (the previous throw's
        # last sample, at rest, was paced to it); in fast mode it runs ahead of the wall.
        start = max(time.time(), self._clock + _SAMPLE_S)
        batch: dict[str, list] = {"times": [], "ball": [], "arm": [], "phase": []}
        ground_truth = messages.message_type("gpn_hil_msgs/msg/BallGroundTruth")

        def flush() -> None:
            if batch["times"] and self.publish_ground_truth is not None:
                times = np.array(batch["times"])
                msg = ground_truth(
                    header=messages.header(float(times[0])),
                    throw_id=throw_id,
                    times=times,
                    ball_positions=np.array(batch["ball"], float).ravel(),
                    arm_positions=np.array(batch["arm"], float).ravel(),
                    phases=np.array(batch["phase"], np.uint8),
                )
                self.publish_ground_truth(messages.encode(msg))
            for values in batch.values():
                values.clear()

        latest: dict = {}

        def step(t: float, q: list, qd: list, ball: tuple, held: bool) -> bool:
            stamp = start + t
            latest.update(stamp=stamp, ball=ball, q=q)
            q_array, qd_array = np.array(q), np.array(qd)
            with self._lock:
                self._state = (stamp, q_array, qd_array)
            batch["times"].append(stamp)
            batch["ball"].append(ball)
            batch["arm"].append(q)
            batch["phase"].append(messages.BALL_HELD if held else messages.BALL_FLYING)
            if stamp - batch["times"][0] >= _BATCH_S - 1e-9:
                flush()
            return not self._stop.is_set() and monitor(t, q_array, qd_array)

        self._executing = True
        try:
            result = self._connected().execute(trajectory, release_time, monitor=step)
        finally:
            self._executing = False
        # Then the ball at rest where it stopped, so the tracker sees it stop.
        if latest:
            for k in range(1, round(_REST_S / _SAMPLE_S) + 1):
                batch["times"].append(latest["stamp"] + k * _SAMPLE_S)
                batch["ball"].append(latest["ball"])
                batch["arm"].append(latest["q"])
                batch["phase"].append(messages.BALL_AT_REST)
                if batch["times"][-1] - batch["times"][0] >= _BATCH_S - 1e-9:
                    flush()
                    if self.realtime:
                        time.sleep(_BATCH_S)
            flush()
            self._clock = latest["stamp"] + _REST_S
        with self._lock:
            self._state = (time.time(), self.model.start_pose.copy(), np.zeros(7))
        if result.stopped_at is not None:
            return ExecutionReport(ExecutionOutcome.STOPPED, "stopped", result.release_time)
        hits = [c for c in result.contacts if c.kind in ("robot-self", "robot-obstacle")]
        if hits:
            first = hits[0]
            return ExecutionReport(
                ExecutionOutcome.COLLISION,
                f"{first.kind}: {first.first} touched {first.second} at {first.time:.3f} s",
                result.release_time,
            )
        return ExecutionReport(ExecutionOutcome.COMPLETED, "", result.release_time)

    def close(self) -> None:
        if self.emulator is not None:
            self.emulator.close()
