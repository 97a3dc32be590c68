"""Why throws through the Baxter wire backend land farther off than through the in-process
emulator: the landing error, the release's lateness and the joint velocities at release, per
command path, on the same targets and seeds.

Each configuration is a whole real-time stack (`local_stack`): the in-process emulator backend,
and the `baxter` backend (the driver speaks ROS 1 over zenoh to the pybullet Baxter impersonating
a Baxter, `robot_emulator/wire_robots.py`) in its shipped POSITION mode at 100 Hz, the same with
the impersonated Baxter holding each position command as a step target (`baxter-step`, its
`--position-targets step`; `baxter` is its default first-order hold), and in VELOCITY mode at
500 Hz. One throw per target (refined, seed = target index, one attempt); per throw:

- the landing error (the tracker's landing against the target);
- the release's lateness: when the driver says the gripper opened (ExecutionResult.release_time)
  against the command's release instant;
- the joint-velocity error at release: the arm's velocity when the ball left (the emulator's
  ground truth, differenced around the first flying sample) against the command's, relative.

    python benchmarks/wire_landing_error.py [--configs emulator baxter baxter-step baxter-velocity]
        [--against TREE --rounds 3]

With `--against TREE` (e.g. `git worktree add /tmp/before <the commit before a change>`) each
config runs on this tree's stack and on TREE's in alternating rounds, so both see the same
machine load, and only the summaries are printed. Configs that need the robot's position models
run on this tree only.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import local_stack
from gpn_hil.interface import messages
from gpn_hil.interface.bus import open_session
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

TARGETS = [(1.0, -0.8), (1.5, 0.0), (0.8, -1.2), (1.2, -1.0), (0.6, -1.5), (1.8, -0.4)]
# name: (backend, driver config, the impersonated Baxter's position targets)
CONFIGS = {
    "emulator": ("emulator", None, None),
    "baxter": ("baxter", None, None),  # deploy/baxter.json's mode: POSITION at 100 Hz
    "baxter-step": ("baxter", None, "step"),
    "baxter-velocity": ("baxter", {"mode": "VELOCITY", "rate_hz": 500}, None),
}


# The ball's release state is fitted to its first FIT_S of flight; an acceleration more than
# CONTACT_ACCELERATION (m/s²) from gravity's between two 1 ms samples is a knock: a contact
# (`Recorder.flight`). Air drag on the ball is under 1 m/s² at its speeds.
FIT_S = 0.02
CONTACT_ACCELERATION = 30.0


class Recorder:
    """The throw commands, execution results and ground-truth samples of a session."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.commands: dict[int, tuple[float, object]] = {}  # throw id → (received, command)
        self.executions: dict[int, object] = {}
        # times, arm, phases, ball
        self.truth: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.subscribers = [
            session.declare_subscriber(messages.THROW_KEY, self._on_command),
            session.declare_subscriber(messages.EXECUTION_KEY, self._on_execution),
            session.declare_subscriber(messages.GROUND_TRUTH_KEY, self._on_truth),
        ]

    def _on_command(self, sample) -> None:
        command = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/ThrowCommand")
        with self.lock:
            self.commands[command.throw_id] = (time.time(), command)

    def _on_execution(self, sample) -> None:
        result = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/ExecutionResult")
        with self.lock:
            self.executions[result.throw_id] = result

    def _on_truth(self, sample) -> None:
        truth = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/BallGroundTruth")
        arm = np.asarray(truth.arm_positions, float).reshape(-1, 7)
        ball = np.asarray(truth.ball_positions, float).reshape(-1, 3)
        with self.lock:
            self.truth.append((np.asarray(truth.times, float), arm, np.asarray(truth.phases), ball))

    def _samples(self) -> tuple[np.ndarray, ...]:
        """All ground-truth samples so far, in time order: times, arm, phases, ball."""
        with self.lock:
            truth = list(self.truth)
        times, arm, phases, ball = (np.concatenate(parts) for parts in zip(*truth, strict=True))
        order = np.argsort(times, kind="stable")
        return times[order], arm[order], phases[order], ball[order]

    def flight(self, after: float, radius: float, gravity: float) -> dict[str, object]:
        """What the ball truly did in the first release after `after` (wall clock), from the
        emulator's 1 kHz ground truth:

        - 'touchdown' (2,) m: where it first touched the floor (NaN if it has not, as far as
          the samples go);
        - 'free_landing' (2,) m: where a drag-free ball would have landed from its first FIT_S
          of flight, the release state as the arm gave it (with the gap's drag it lands a
          little short of that);
        - 'knock_s' (s after release), 'knock_xyz' (3,) m and 'knock_q' (7,) the arm's joint
          angles then: the first knock after the fit's window, an acceleration more than
          CONTACT_ACCELERATION from gravity's between two samples (a ball the arm hit after
          release, or that met anything; air drag, a few per cent of g, bends the path
          smoothly and is no knock); NaN if it took none before touching the floor.

        Empty if no release was seen.
        """
        times, arm, phases, ball = self._samples()
        late = np.flatnonzero((times[1:] > after) & (phases[:-1] == 0) & (phases[1:] == 1))
        if not len(late):
            return {}
        k = late[0] + 1
        t = times[k:] - times[k]
        path = ball[k:]
        fit = t <= FIT_S
        # Least squares for p0, v0 with known gravity: p(t) + ½ g t² ẑ = p0 + v0 t.
        lifted = path[fit] + 0.5 * gravity * np.outer(t[fit] ** 2, [0.0, 0.0, 1.0])
        design = np.column_stack([np.ones(fit.sum()), t[fit]])
        (p0, v0), *_ = np.linalg.lstsq(design, lifted, rcond=None)
        height = p0[2] - radius
        fall = (v0[2] + np.sqrt(v0[2] ** 2 + 2.0 * gravity * max(height, 0.0))) / gravity
        down = np.flatnonzero(path[:, 2] <= radius + 0.002)
        end = down[0] if len(down) else len(path) - 1
        # Second differences on the (possibly uneven) sample times, before the touchdown's
        # sample (the floor's own contact is no knock).
        dt = np.diff(t[:end])
        velocity = np.diff(path[:end], axis=0) / np.maximum(dt, 1e-9)[:, None]
        middle = 0.5 * (dt[1:] + dt[:-1])
        acceleration = np.diff(velocity, axis=0) / np.maximum(middle, 1e-9)[:, None]
        acceleration[:, 2] += gravity
        knocked = np.linalg.norm(acceleration, axis=1) > CONTACT_ACCELERATION
        # After the fit's window (the fingers opening may touch the ball as it leaves).
        knocks = np.flatnonzero(knocked & (t[1 : end - 1] > FIT_S))
        knock = knocks[0] + 1 if len(knocks) else None
        return {
            "touchdown": path[end, :2] if len(down) else np.full(2, np.nan),
            "free_landing": p0[:2] + v0[:2] * fall,
            "knock_s": float(t[knock]) if knock is not None else np.nan,
            "knock_xyz": path[knock] if knock is not None else np.full(3, np.nan),
            "knock_q": arm[k + knock] if knock is not None else np.full(7, np.nan),
        }

    def velocity_error(self, throw_id: int, after: float) -> float:
        """|q̇ at release − commanded q̇| / |commanded q̇| for a throw whose command arrived at
        `after` (wall clock): the first held → flying sample after it is the release."""
        with self.lock:
            _, command = self.commands[throw_id]
        times, arm, phases, _ = self._samples()
        late = np.flatnonzero((times[1:] > after) & (phases[:-1] == 0) & (phases[1:] == 1))
        if not len(late):
            return float("nan")
        k = late[0] + 1
        measured = (arm[k + 2] - arm[k - 2]) / (times[k + 2] - times[k - 2])
        points = command.trajectory.points
        names = list(command.trajectory.joint_names)
        order = [names.index(joint) for joint in RIGHT_ARM_JOINTS]  # any order on the wire
        trajectory = JointTrajectory(
            np.array([messages.seconds(p.time_from_start) for p in points]),
            np.array([p.positions for p in points])[:, order],
            np.array([p.velocities for p in points])[:, order],
            np.zeros((len(points), 7)),
            RIGHT_ARM_JOINTS,
        )
        _, commanded = trajectory.interpolate(np.array([command.release_time]))
        return float(np.linalg.norm(measured - commanded[0]) / np.linalg.norm(commanded[0]))

    def close(self) -> None:
        for subscriber in self.subscribers:
            subscriber.undeclare()


def run(name: str) -> list[tuple[float, float, float]]:
    """(landing error m, release lateness s, relative velocity error) per target."""
    backend, config, targets = CONFIGS[name]
    rows = []
    with (
        local_stack(backend=backend, driver_config=config, position_targets=targets) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        recorder, operator = Recorder(session), Operator(session)
        for seed, target in enumerate(TARGETS):
            sent = time.time()
            _, attempts = operator.throw(target, 0.05, 1, seed=seed, timeout_s=120)
            attempt = attempts[0]
            wait_until = time.monotonic() + 5.0  # a hang guard: the result came before the answer
            while attempt.throw_id not in recorder.executions and time.monotonic() < wait_until:
                time.sleep(0.05)
            execution = recorder.executions.get(attempt.throw_id)
            _, command = recorder.commands[attempt.throw_id]
            late = execution.release_time - command.release_time if execution else np.nan
            error = attempt.error_m if attempt.error_m is not None else np.nan
            rows.append((error, late, recorder.velocity_error(attempt.throw_id, sent)))
        operator.close()
        recorder.close()
    return rows


@contextlib.contextmanager
def daemons_from(tree: Path) -> Iterator[None]:
    """The stack's daemons run `tree`'s code for the block: `python -m` looks in the working
    directory first, then on PYTHONPATH (this process keeps its own code, the client side)."""
    here, path = Path.cwd(), os.environ.get("PYTHONPATH")
    os.chdir(tree)
    os.environ["PYTHONPATH"] = str(tree)
    try:
        yield
    finally:
        os.chdir(here)
        if path is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = path


def describe(rows: list[tuple[float, float, float]]) -> str:
    error, velocity = np.array([row[0] for row in rows]), np.array([row[2] for row in rows])
    return (
        f"landing error median {100 * np.nanmedian(error):.1f} cm, mean "
        f"{100 * np.nanmean(error):.1f} cm, max {100 * np.nanmax(error):.1f} cm; joint velocity "
        f"off median {100 * np.nanmedian(velocity):.0f} %, mean {100 * np.nanmean(velocity):.0f} %"
    )


def side_by_side(configs: list[str], tree: Path, rounds: int) -> None:
    """Each config on this tree's stack and on `tree`'s, in alternating rounds (same load)."""
    # Another tree may not know the robot's position models: those configs run here only.
    theirs_too = [name for name in configs if CONFIGS[name][2] is None]
    ours: dict[str, list] = {name: [] for name in configs}
    theirs: dict[str, list] = {name: [] for name in theirs_too}
    for _ in range(rounds):
        for name in configs:
            ours[name] += run(name)
            if name in theirs:
                with daemons_from(tree):
                    theirs[name] += run(name)
    for name in configs:
        print(f"{name}, this tree ({len(ours[name])} throws): {describe(ours[name])}")
        if name in theirs:
            print(f"{name}, {tree} ({len(theirs[name])} throws): {describe(theirs[name])}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS))
    parser.add_argument(
        "--against",
        type=Path,
        help="another checkout (e.g. a `git worktree` of the commit before) whose stack runs the "
        "same configs in alternating rounds; summaries only",
    )
    parser.add_argument("--rounds", type=int, default=3, help="alternations with --against")
    args = parser.parse_args()
    if args.against:
        side_by_side(args.configs, args.against.resolve(), args.rounds)
        return
    results = {name: run(name) for name in args.configs}
    print("landing error cm, release lateness ms, joint-velocity error at release % per target")
    print("target        " + "".join(f"{name:>26}" for name in results))
    for k, target in enumerate(TARGETS):
        cells = "".join(
            f"{100 * e:9.1f} {1e3 * lag:6.1f} {100 * v:8.0f}  "
            for e, lag, v in (results[name][k] for name in results)
        )
        print(f"({target[0]:+.1f}, {target[1]:+.1f})  {cells}")
    for name, rows in results.items():
        error, lag, velocity = (np.nanmean([row[i] for row in rows]) for i in range(3))
        print(
            f"{name}: mean landing error {100 * error:.1f} cm, release {1e3 * lag:.1f} ms late, "
            f"joint velocity off by {100 * velocity:.0f} % at release"
        )


if __name__ == "__main__":
    main()
