"""Serving any `ArmDriver` on the contract, with the safety that does not depend on the backend.

`DriverServer` subscribes to throw commands, e-stop, the planner's heartbeat and obstacle maps;
publishes joint states (100 Hz), driver status (10 Hz and on every change) and one execution
result per accepted throw. It owns the state machine:

    idle ──valid command──▶ executing ──done──▶ idle
      ▲                        │ e-stop (any time)
      └──e-stop cleared── estop ◀┘            fault: the backend reports one; no command runs

A backend whose fault check raises is taken as faulted, and the threads that publish joint
states and status outlive any backend exception (logged once), retrying every period.

On robot/right_arm/home (std_msgs/Empty) an idle driver drives the arm to the start pose, where
every throw starts (after a stopped throw a real arm is left where it stopped).

A command is accepted only when idle and after every check of `validate_throw`; a refused
command changes nothing and its reason goes out in the status (`reason`, `rejected` count).
Mid-throw, the arm holds its position at once on e-stop, or when the planner's heartbeat has been
silent for `SafetySettings.watchdog_s` (the watchdog).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from gpn_hil.interface import messages
from gpn_hil.interface.arm import (
    HOME_REFUSED,
    HOMING_REASON,
    ArmDriver,
    CommandRejectedError,
    DriverState,
    ExecutionOutcome,
    ExecutionReport,
    SafetySettings,
    home_ended_reason,
    joint_state_msg,
    validate_throw,
)
from gpn_hil.interface.bus import declare_exact_subscriber, declare_publisher
from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError, check_world_map

logger = logging.getLogger(__name__)


class DriverServer:
    """The contract around one driver.

    Args:
        driver: a connected `ArmDriver`.
        session: an open zenoh session.
        settings: `SafetySettings`.
        state_hz: joint-state rate.
    """

    def __init__(
        self,
        driver: ArmDriver,
        session: zenoh.Session,
        settings: SafetySettings | None = None,
        state_hz: float = 100.0,
    ) -> None:
        self.driver = driver
        self.session = session
        self.settings = settings or SafetySettings()
        self.state_period = 1.0 / state_hz
        self.state = DriverState.IDLE
        self.reason = ""
        self.throw_id = 0
        self.rejected = 0
        self._estop = threading.Event()
        self._estop_lock = threading.Lock()  # engage, release and starting a throw, one at a time
        self._last_heartbeat = 0.0
        self._stop_reason = ""
        self._inbox: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._running = threading.Event()
        self._running.set()
        # Joint states go as plain puts, not through a declared publisher: a declared one sends
        # only once the router has told it of a matching subscriber, and this stream's
        # subscribers (a console, a recorder) join late. A CI run on a loaded machine saw a
        # recorder get every other key and no joint state for 60 s, where the publisher had
        # never had a subscriber before; a plain put always reaches the router, at 60 kB/s.
        self._states_key = zenoh.KeyExpr(messages.JOINT_STATES_KEY)
        self._status = declare_publisher(session, messages.DRIVER_STATUS_KEY)
        self._results = declare_publisher(session, messages.EXECUTION_KEY)
        queued = {
            messages.THROW_KEY: "throw",
            messages.OBSTACLES_KEY: "obstacles",
            messages.HOME_KEY: "home",
        }
        at_once = {
            messages.ESTOP_RELEASE_KEY: self._on_estop_release,
            messages.HEARTBEAT_KEY: self._on_heartbeat,
        }
        self._subscribers = [
            declare_exact_subscriber(session, key, self._queue(kind), self._note)
            for key, kind in queued.items()
        ] + [
            declare_exact_subscriber(session, key, handler, self._note)
            for key, handler in at_once.items()
        ]
        # An engage is taken from any key that overlaps robot/estop (`robot/**` too): stopping
        # is the one command that is never refused for how it was addressed.
        self._subscribers.append(session.declare_subscriber(messages.ESTOP_KEY, self._on_estop))
        # The obstacles placed in the arm's world, for whoever asks (a console that starts
        # after a map was put); None until a map is placed.
        self._world: ObstacleMap | None = None
        self._world_queries = session.declare_queryable(
            messages.OBSTACLES_KEY, self._on_world_query
        )
        self._threads = [
            threading.Thread(target=self._publish_states, name="joint-states", daemon=True),
            threading.Thread(target=self._publish_status_periodically, name="status", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    # -- inputs that act at once --------------------------------------------------------------

    def _queue(self, kind: str) -> Callable[[zenoh.Sample], None]:
        return lambda sample: self._inbox.put((kind, sample))

    def _on_estop(self, sample) -> None:
        try:
            engaged = messages.decode(sample.payload.to_bytes(), "std_msgs/msg/Bool").data
        except messages.MessageError as exc:
            self._refuse(f"bad e-stop message: {exc}")
            return
        if not engaged:
            # Anyone may engage the e-stop; releasing it has its own key, which the router
            # grants only to the planner and admin users.
            self._refuse(
                f"e-stop not released: false on {messages.ESTOP_KEY} is refused; "
                f"release on {messages.ESTOP_RELEASE_KEY}"
            )
            return
        with self._estop_lock:
            self._estop.set()
            self._stop_reason = "e-stop"
            self.driver.stop()
            self._set(DriverState.ESTOP, "e-stop engaged")
        logger.warning("e-stop engaged")

    def _on_estop_release(self, sample) -> None:
        try:
            messages.decode(sample.payload.to_bytes(), "std_msgs/msg/Empty")
        except messages.MessageError as exc:
            self._refuse(f"bad e-stop release: {exc}")
            return
        with self._estop_lock:
            if not self._estop.is_set():
                return
            self._estop.clear()
            self._set(DriverState.IDLE, "e-stop cleared")
        logger.warning("e-stop cleared")

    def _on_heartbeat(self, sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "std_msgs/msg/Header")
        except messages.MessageError as exc:
            self._refuse(f"bad heartbeat: {exc}")
            return
        # Bounded like a command's stamp: one replayed from long ago, or stamped ahead by a bad
        # clock, says nothing about the planner now. (Not the watchdog's 0.25 s: on a loaded
        # host delivery alone can take that long, and the watchdog judges arrivals anyway.)
        problem = messages.stamp_problem(
            messages.seconds(msg.stamp), time.time(), self.settings.max_age_s
        )
        if problem is not None:
            self._note(f"heartbeat ignored: {problem}")
            return
        self._last_heartbeat = time.monotonic()

    # -- state and status ---------------------------------------------------------------------

    def _set(self, state: DriverState, reason: str = "") -> None:
        with self._lock:
            # The e-stop latch dominates: no state but "estop" while it is engaged (a fault that
            # comes and goes under it must not leave the driver idle).
            if self._estop.is_set() and state != DriverState.ESTOP:
                state, reason = DriverState.ESTOP, f"e-stop engaged ({state}: {reason})"
            self.state, self.reason = state, reason
        self.publish_status()

    def _note(self, reason: str) -> None:
        """Count and log a refused message without making it the status's reason, which says
        why the last command was refused (the client reads it): a heartbeat or a wildcard put
        must not overwrite that."""
        with self._lock:
            self.rejected += 1
        logger.warning("refused: %s", reason)
        self.publish_status()

    def _refuse(self, reason: str) -> None:
        with self._lock:
            self.rejected += 1
            self.reason = reason
        logger.warning("refused: %s", reason)
        self.publish_status()

    def publish_status(self) -> None:
        # Built and put under the lock: the periodic round's status, read before a change,
        # could go out after the change's own, "executing" after "idle". (The status
        # publisher drops rather than blocks, so the put never holds the lock for long.)
        with self._lock:
            msg = messages.message_type("gpn_hil_msgs/msg/DriverStatus")(
                header=messages.header(time.time(), "base"),
                backend=self.driver.backend,
                state=self.state,
                reason=self.reason,
                throw_id=self.throw_id,
                rejected=self.rejected,
            )
            self._status.put(messages.encode(msg))

    def _publish_status_periodically(self) -> None:
        failing = False  # log a failing round once, not 10 times a second
        while self._running.is_set():
            try:
                self._watch_faults()
                failing = False
            except Exception:  # the thread that turns faults into FAULT must not die
                if not failing:
                    logger.exception("the status round failed; retrying every period")
                failing = True
            time.sleep(0.1)

    def _watch_faults(self) -> None:
        """One status round: a fault the backend reports (or a fault check that raises: a
        backend that cannot say whether it is healthy is taken as faulted) stops the arm and
        sets FAULT; a cleared one sets IDLE; else the status goes out as it is."""
        try:
            fault = self.driver.fault()
        except Exception as exc:
            fault = f"the backend's fault check failed: {exc}"
        if fault and self.state != DriverState.FAULT:
            logger.error("fault: %s", fault)
            try:
                self.driver.stop()
            finally:  # FAULT even where stopping raised: no command may run
                self._set(DriverState.FAULT, fault)
        elif not fault and self.state == DriverState.FAULT:
            self._set(DriverState.IDLE, "fault cleared")
        else:
            self.publish_status()

    def _publish_states(self) -> None:
        next_time = time.monotonic()
        failing = False  # log a failing publish once, not 100 times a second
        while self._running.is_set():
            # One failed read or put must not end the stream for good: the driver would go on
            # taking throws while every console and monitor saw an arm that never moves.
            try:
                stamp, q, qd = self.driver.joint_state()
                if np.isfinite(q).all():
                    self.session.put(
                        self._states_key,
                        messages.encode(joint_state_msg(stamp, self.driver.joint_names, q, qd)),
                    )
                if failing:
                    logger.warning("joint states publish again")
                failing = False
            except Exception:
                if not failing:
                    logger.exception("joint states not published; retrying every period")
                failing = True
            next_time += self.state_period
            delay = next_time - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_time = time.monotonic()

    # -- the serving loop ----------------------------------------------------------------------

    def poll(self, timeout: float = 0.1) -> None:
        """Handle one queued command or obstacle map, if any arrives within `timeout`."""
        try:
            kind, sample = self._inbox.get(timeout=timeout)
        except queue.Empty:
            return
        payload = sample.payload.to_bytes()
        if kind == "obstacles":
            self._handle_obstacles(payload)
        elif kind == "home":
            self._handle_home(payload)
        else:
            self._handle_throw(payload)

    def _handle_obstacles(self, payload: bytes) -> None:
        if self.state == DriverState.EXECUTING:
            self._refuse("obstacle map refused: a throw is executing")
            return
        try:
            obstacles = ObstacleMap.decode(payload, messages.OBSTACLES_KEY)
            check_world_map(obstacles, messages.OBSTACLES_KEY)
        except ObstacleMapError as exc:
            self._refuse(f"bad obstacle map: {exc}")
            return
        if not self.driver.set_obstacles(tuple(obstacles.obstacles)):
            self._refuse(
                f"obstacle map refused: the {self.driver.backend} backend drives a real arm, "
                "whose obstacles are physical (tell the planner of them with a request's "
                "obstacles)"
            )
            return
        self._world = obstacles
        logger.info("obstacle map with %d boxes placed", len(obstacles.obstacles))

    def _on_world_query(self, query) -> None:
        """Answer a get on world/obstacles with the map placed now (an empty one before any)."""
        world = self._world or ObstacleMap((), "nothing placed yet")
        query.reply(messages.OBSTACLES_KEY, json.dumps(world.to_dict()).encode())

    def _handle_home(self, payload: bytes) -> None:
        try:
            messages.decode(payload, "std_msgs/msg/Empty")
        except messages.MessageError as exc:
            self._refuse(f"bad home command: {exc}")
            return
        if self.state != DriverState.IDLE:
            self._refuse(f"{HOME_REFUSED}: the driver is {self.state} ({self.reason})")
            return
        self._set(DriverState.EXECUTING, HOMING_REASON)
        # Only the e-stop can stop a homing move: no planner sends heartbeats for it.
        report = self.driver.home(lambda t, q, qd: not self._estop.is_set())
        logger.info("home: %s %s", report.outcome, report.reason)
        if self._estop.is_set():
            self._set(DriverState.ESTOP, "e-stop engaged")
        else:
            self._set(DriverState.IDLE, home_ended_reason(report))

    def _handle_throw(self, payload: bytes) -> None:
        try:
            msg = messages.decode(payload, "gpn_hil_msgs/msg/ThrowCommand")
        except messages.MessageError as exc:
            self._refuse(f"bad throw command: {exc}")
            return
        if self.state != DriverState.IDLE:
            self._refuse(
                f"throw {msg.throw_id} refused: the driver is {self.state} ({self.reason})"
            )
            return
        _, present, _ = self.driver.joint_state()
        try:
            trajectory, release = validate_throw(msg, self.driver.limits, present, self.settings)
            self.driver.check(trajectory, release)
        except CommandRejectedError as exc:
            self._refuse(f"throw {msg.throw_id} refused: {exc}")
            return
        except Exception as exc:  # a backend's check that fails is a refusal, not a crash
            logger.exception("throw %d: the backend's check failed", msg.throw_id)
            self._refuse(f"throw {msg.throw_id} refused: the backend's check failed: {exc}")
            return
        with self._estop_lock:  # an e-stop engaged while this was validated wins
            if self._estop.is_set():
                self._refuse(f"throw {msg.throw_id} refused: the driver is estop")
                return
            with self._lock:
                self.throw_id = msg.throw_id
            self._stop_reason = ""
            self._last_heartbeat = time.monotonic()
            self._set(DriverState.EXECUTING, "")
        try:
            report = self.driver.execute(msg.throw_id, trajectory, release, self._monitor)
        except Exception as exc:  # the backend failed mid-throw: hold, and still answer
            logger.exception("throw %d: the backend failed", msg.throw_id)
            try:
                self.driver.stop()
            except Exception:
                logger.exception("throw %d: the backend failed to stop too", msg.throw_id)
            report = ExecutionReport(ExecutionOutcome.STOPPED, f"backend error: {exc}")
        if report.outcome == ExecutionOutcome.STOPPED and self._stop_reason:
            report = type(report)(ExecutionOutcome.STOPPED, self._stop_reason, report.release_time)
        result = messages.message_type("gpn_hil_msgs/msg/ExecutionResult")(
            header=messages.header(time.time(), "base"),
            throw_id=msg.throw_id,
            outcome=report.outcome,
            reason=report.reason,
            release_time=float("nan") if report.release_time is None else report.release_time,
        )
        # The status first: a client that has the result may send the next throw at once, and
        # must find the driver idle (both go out on this session in order). The other way
        # round, through the Baxter wire, the next throw was refused as "executing".
        if self._estop.is_set():
            self._set(DriverState.ESTOP, "e-stop engaged")
        else:
            self._set(DriverState.IDLE, report.reason)
        self._results.put(messages.encode(result))
        logger.info("throw %d: %s %s", msg.throw_id, report.outcome, report.reason)

    def _monitor(self, t: float, q: np.ndarray, qd: np.ndarray) -> bool:
        if self._estop.is_set():
            return False
        silent = time.monotonic() - self._last_heartbeat
        if silent > self.settings.watchdog_s:
            self._stop_reason = f"watchdog: planner silent for {silent:.2f} s"
            logger.warning(self._stop_reason)
            return False
        return True

    def serve(self, stop: threading.Event) -> None:
        """Serve until `stop` is set."""
        self.publish_status()
        while not stop.is_set():
            try:
                self.poll()
            except Exception:  # a bug must not take the driver down; the arm holds
                logger.exception("internal error; holding the arm and going on")
                self.driver.stop()
                self._set(DriverState.IDLE, "internal error (see the driver's log)")

    def close(self) -> None:
        self._running.clear()
        for thread in self._threads:
            thread.join(timeout=1)
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._world_queries.undeclare()
