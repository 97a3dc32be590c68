"""Throws that go wild through the Baxter wire: what the stack did on each, recorded as it ran.

Runs one of `gpn-hil experiment 1r`'s stacks (default the POSITION + gap column, the one whose
throws went 1 m off now and then) on Experiment 1's grid, seeds 0 … n − 1, one attempt each, and
records per throw, from this process's session on the same router:

- the landing error (the tracker's landing against the target) and the outcome;
- the release's lateness (the driver's ExecutionResult.release_time against the command's);
- the arm's joint velocity at release (emulator ground truth) against the command's, relative;
- the ball's true flight (emulator ground truth): where it touched down, where its free flight
  from release would have, how far the tracker's landing was from the true one, and where its
  path first took a knock (a ball the arm hit after release, or that met something), with the
  robot's link nearest that point;
- the JointCommand stream the driver sent the robot while the throw ran (`baxter_keys`'s
  "command" key): the longest gap between two commands, and how many gaps exceeded twice the
  command period.

Then every throw that landed farther than `--wild` off (or not at all) is printed with those
figures, beside the medians of the rest, so a wild throw can be told apart: a stalled stream,
a late release, a wrong release velocity, or none of these (then the cause is elsewhere).

`--load busy` runs two busy loops (`python -c "while True: pass"`) beside the stack while it
throws, as a 2-core host busy with other work has; `--load busy-nice` runs them at nice 19, so
that every stack process comes before them: whether what goes wrong under load is the CPU the
stack is denied. `--favour NAME` (root) puts one stack process alone ahead of the loops (nice
−10): which process's CPU it is. Each stack process's CPU use over the throws is printed too, as
a share of one core (Linux: read from /proc).

    python benchmarks/wild_throws.py [--column baxter+gap] [--throws 3] [--wild 0.3]
        [--load none|busy|busy-nice] [--favour wire_robot|driver|tracker|planner|router]
        [--robust] [--record FILE.mcap]
        [--results report/results.json] [--json FILE]
    python benchmarks/wild_throws.py --summarise FILE   # a saved run's rows, printed again

Real time: about 4 s a throw (75 throws: 5 min).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import fcl
import numpy as np
from process_cpu import CpuMeter, descendants, module_of, renice  # this folder's
from wire_landing_error import Recorder  # this folder's: the same recording

from gpn_hil import shipped
from gpn_hil.drivers.baxter import BaxterConfig
from gpn_hil.experiments.through_stack import COLUMNS, GAP_SEED, REQUEST_TIMEOUT_S, TAU
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.recording import Recorder as SessionRecorder
from gpn_hil.hil.stack import local_stack
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.requests import AttemptOutcome
from gpn_hil.interface.ros1 import baxter_keys
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.geometry import robot_geometry

STACK_MODULES = ("gpn_hil.", "robot_emulator.", "tracking.")
# --favour: the stack process put ahead of the busy loops (nice FAVOURED_NICE; root only).
FAVOURABLE = {
    "wire_robot": "robot_emulator.wire_robots",
    "driver": "gpn_hil.drivers.daemon",
    "tracker": "tracking.daemon",
    "planner": "gpn_hil.hil.planner_daemon",
    "router": "gpn_hil.interface.router",
}
FAVOURED_NICE = -10
LANDED = (str(AttemptOutcome.HIT), str(AttemptOutcome.MISS))


@contextlib.contextmanager
def busy(load: str) -> Iterator[None]:
    """Two busy loops for the block when `load` is "busy" (at nice 19: "busy-nice"). Each loop
    ends by itself once this process is gone, however it ends (a SIGKILL runs no `finally`)."""
    spin = f"import os\nwhile os.getppid() == {os.getpid()}: pass"
    hogs: list[subprocess.Popen] = []
    try:
        if load in ("busy", "busy-nice"):
            nice = ["nice", "-n", "19"] if load == "busy-nice" else []
            hogs += [subprocess.Popen([*nice, sys.executable, "-c", spin]) for _ in range(2)]
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


class CommandStream:
    """When each JointCommand for the right limb reached this session (wall clock)."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.arrivals: list[float] = []
        self.subscriber = session.declare_subscriber(
            baxter_keys("right")["command"], lambda sample: self._add(time.time())
        )

    def _add(self, arrived: float) -> None:
        with self.lock:
            self.arrivals.append(arrived)

    def gaps_between(self, start: float, end: float) -> np.ndarray:
        """s between consecutive commands that arrived within [start, end]."""
        with self.lock:
            times = np.array(self.arrivals)
        inside = times[(times >= start) & (times <= end)]
        return np.diff(inside)

    def close(self) -> None:
        self.subscriber.undeclare()


def favour(module: str) -> None:
    """Put the stack process running `module` (a child of this one) at nice `FAVOURED_NICE`,
    every thread, so that on a busy host it alone comes before the busy loops."""
    found = [pid for pid in descendants(os.getpid()) if module_of(pid) == module]
    if not found:
        raise SystemExit(f"no stack process runs {module}")
    try:
        for pid in found:
            renice(pid, FAVOURED_NICE)
    except PermissionError:
        raise SystemExit("--favour needs root (or CAP_SYS_NICE) for a negative nice") from None


def run(
    column: str,
    targets: np.ndarray,
    throws: int,
    load: str,
    favoured: str | None = None,
    robust: bool = False,
    record: Path | None = None,
) -> list[dict]:
    """One row per throw: target index, seed, error, outcome (and reason), lateness, velocity
    error, command gaps; prints the stack processes' CPU use. `favoured`: a `FAVOURABLE` name,
    the one stack process put ahead of everything else on the host. `robust`: the planner runs
    with --robust. `record`: every contract key of the session goes to this MCAP file
    (`gpn_hil.hil.recording`), the tracker's frames and landings with the ground truth."""
    stack = COLUMNS[column]
    model = BaxterModel()
    ball = (model.ball_radius, model.config.gravity)
    period = (
        1.0 / BaxterConfig(**(stack.driver_config or {})).rate_hz
    )  # the driver's command period
    rows = []
    with (
        local_stack(
            backend=stack.backend,
            fast=stack.fast,
            model=str(shipped.PLANNER_MODEL),
            robust=robust or stack.robust,
            reality_gap={"seed": GAP_SEED} if stack.gap else None,
            driver_config=stack.driver_config,
        ) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        recorder, stream, operator = Recorder(session), CommandStream(session), Operator(session)
        recording = SessionRecorder(session, record) if record is not None else None
        if favoured is not None:
            favour(FAVOURABLE[favoured])
        meter = CpuMeter()
        started = time.monotonic()
        meter.start()
        with busy(load):
            for index, target in enumerate(targets):
                for seed in range(throws):
                    asked = time.time()
                    result, attempts = operator.throw(
                        target, TAU, 1, adapt=False, seed=seed, timeout_s=REQUEST_TIMEOUT_S
                    )
                    done = time.time()
                    row = {"target": index, "seed": seed, "error": np.nan, "late_ms": np.nan}
                    row |= {"velocity": np.nan, "max_gap_ms": np.nan, "long_gaps": 0}
                    row |= {"truth": np.nan, "free": np.nan, "tracked": np.nan}
                    row |= {"knock_s": np.nan, "knock_xyz": [np.nan] * 3}
                    row["outcome"] = str(attempts[0].outcome) if attempts else str(result.status)
                    row["reason"] = attempts[0].reason if attempts else result.reason
                    attempt = attempts[0] if attempts else None
                    if attempt is not None and attempt.outcome in LANDED:
                        row["error"] = attempt.error_m  # the tracker's, whatever was recorded
                    if attempt is not None and attempt.throw_id in recorder.commands:
                        received, command = recorder.commands[attempt.throw_id]
                        execution = recorder.executions.get(attempt.throw_id)
                        if execution is not None:
                            row["late_ms"] = 1e3 * (execution.release_time - command.release_time)
                        row["velocity"] = recorder.velocity_error(attempt.throw_id, asked)
                        row |= flight_figures(recorder.flight(asked, *ball), target, attempt)
                        gaps = stream.gaps_between(received, done)
                        if len(gaps):
                            row["max_gap_ms"] = 1e3 * float(gaps.max())
                            row["long_gaps"] = int((gaps > 2 * period).sum())
                    rows.append(row)
            wall = time.monotonic() - started
            shares = {
                label: seconds / wall
                for label, seconds in meter.used().items()
                if label.startswith(STACK_MODULES)
            }
        print(
            f"CPU use over the {wall:.0f} s of throws, share of one core: "
            + ", ".join(f"{module} {share:.2f}" for module, share in sorted(shares.items()))
        )
        operator.close()
        stream.close()
        recorder.close()
        if recording is not None:
            print(f"recorded: {recording.close()}")
    return rows


def flight_figures(flight: dict, target: np.ndarray, attempt) -> dict:
    """A row's ground-truth fields from `Recorder.flight`: the true touchdown's and the free
    flight's distances from the target, the tracked landing's from the true touchdown, m, and
    where the path first took a knock."""
    if not flight:
        return {}
    touchdown = np.asarray(flight["touchdown"], float)
    tracked = np.nan
    if attempt.observed is not None and attempt.outcome in LANDED:
        tracked = float(np.linalg.norm(np.asarray(attempt.observed, float) - touchdown))
    return {
        "truth": float(np.linalg.norm(touchdown - target)),
        "free": float(np.linalg.norm(np.asarray(flight["free_landing"]) - target)),
        "tracked": tracked,
        "knock_s": flight["knock_s"],
        "knock_xyz": np.asarray(flight["knock_xyz"], float).tolist(),
        "knock_q": np.asarray(flight["knock_q"], float).tolist(),
    }


def summary(rows: list[dict]) -> str:
    """Medians (and the velocity's p90) of a set of throws' figures."""

    def of(field: str, q: float = 50) -> float:
        values = np.array([row.get(field, np.nan) for row in rows], float)
        return float(np.nanpercentile(values, q)) if np.isfinite(values).any() else np.nan

    return (
        f"landing error median {100 * of('error'):.1f} cm, release late {of('late_ms'):.1f} ms, "
        f"joint velocity off {100 * of('velocity'):.0f} % (p90 {100 * of('velocity', 90):.0f} "
        f"%), longest command gap {of('max_gap_ms'):.1f} ms, true touchdown "
        f"{100 * of('truth'):.1f} cm off, tracked {100 * of('tracked'):.1f} cm from it (medians)"
    )


def describe(rows: list[dict], targets: np.ndarray, wild: float) -> None:
    """Print all throws, the wild ones (farther than `wild` off, or not landed) and the rest."""
    surfaces = RobotSurfaces(BaxterModel())
    error = np.array([row["error"] for row in rows], float)
    landed = np.isfinite(error)
    print(
        f"{len(rows)} throws: {landed.sum()} landed, {(error <= wild).sum()} within {wild} m, "
        f"{(error <= TAU).sum()} within τ = {TAU} m; {summary(rows)}"
    )
    far = [row for row in rows if row["error"] > wild]
    lost = [row for row in rows if not np.isfinite(row["error"])]
    near = [row for row in rows if row["error"] <= wild]
    outcomes = sorted({row["outcome"] for row in lost})
    counts = ", ".join(f"{sum(r['outcome'] == o for r in lost)} {o}" for o in outcomes)
    print(f"  landed farther than {wild} m ({len(far)}): {summary(far) if far else '-'}")
    print(f"  within {wild} m ({len(near)}): {summary(near) if near else '-'}")
    print(f"  not landed ({len(lost)}): {counts or '-'}")
    for row in far + lost:
        x, y = targets[row["target"]]
        print(
            f"    target {row['target']} ({x:+.2f}, {y:+.2f}) seed {row['seed']}: "
            f"{row['outcome']} {row.get('reason', '')!r}, error {100 * row['error']:.1f} cm, "
            f"release late {row['late_ms']:.1f} ms, joint velocity off "
            f"{100 * row['velocity']:.0f} %, longest command gap {row['max_gap_ms']:.1f} ms, "
            f"{row['long_gaps']} long gaps"
        )
        print("      " + ground_truth(row, surfaces))


class RobotSurfaces:
    """The robot's collision shapes (the URDF's, as python-fcl checks them), posed at a joint
    configuration: which one a ball at a point is nearest, to name what a deflected ball met."""

    def __init__(self, model: BaxterModel) -> None:
        self.geometry = robot_geometry(model)
        self.ball = fcl.Sphere(model.ball_radius)
        self.objects = [fcl.CollisionObject(shape.fcl_geometry()) for shape in self.geometry.shapes]

    def nearest(self, q: np.ndarray, point: np.ndarray) -> tuple[str, float]:
        """(link, m) the shape nearest a ball centred at `point` with the right arm at `q`
        (7,), and the gap between their surfaces (0 or less: touching; python-fcl gives −1 for
        shapes that overlap)."""
        kinematics = self.geometry.kinematics
        frames = kinematics.joint_frames(np.asarray(q, float)[None])
        ball = fcl.CollisionObject(self.ball, fcl.Transform(np.asarray(point, float)))
        best = ("nothing", np.inf)
        for shape, body in zip(self.geometry.shapes, self.objects, strict=True):
            pose = kinematics.link_pose(shape.link, frames)
            world = (pose if pose.ndim == 2 else pose[0]) @ shape.origin
            body.setTransform(fcl.Transform(world[:3, :3], world[:3, 3]))
            gap = fcl.distance(ball, body, fcl.DistanceRequest(), fcl.DistanceResult())
            if gap < best[1]:
                best = (shape.link, float(gap))
        return best


def ground_truth(row: dict, surfaces: RobotSurfaces) -> str:
    """What the emulator's ground truth says of a throw: where the ball truly touched down,
    where its free flight from release would have, how far the tracker's landing was from the
    true one, and where its path first took a knock (hit by the arm, or met something)."""
    if not np.isfinite(row.get("free", np.nan)):
        return "ground truth: none recorded (no release seen, or a run from before it was)"
    touched = (
        f"touched down {100 * row['truth']:.1f} cm off"
        if np.isfinite(row["truth"])
        else "not seen touching the floor"
    )
    text = (
        f"ground truth: {touched}, its free flight from release {100 * row['free']:.1f} cm "
        f"off, tracked {100 * row['tracked']:.1f} cm from the true touchdown"
    )
    if np.isfinite(row.get("knock_s", np.nan)):
        x, y, z = row["knock_xyz"]
        text += (
            f"; knocked {1e3 * row['knock_s']:.0f} ms after release at "
            f"({x:+.2f}, {y:+.2f}, {z:.2f}) m"
        )
        if "knock_q" in row:  # not in runs from before it was recorded
            q, point = np.array(row["knock_q"]), np.array(row["knock_xyz"])
            link, gap = surfaces.nearest(q, point)
            near = "touching" if gap <= 0 else f"{100 * gap:.1f} cm from"
            text += f", {near} the robot's {link} (nearest)"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--column", choices=list(COLUMNS), default="baxter+gap")
    parser.add_argument("--throws", type=int, default=3, help="seeds per target (3)")
    parser.add_argument("--wild", type=float, default=0.3, help="m off that counts as wild")
    parser.add_argument("--load", choices=["none", "busy", "busy-nice"], default="none")
    parser.add_argument(
        "--favour",
        choices=list(FAVOURABLE),
        help=f"put this one stack process at nice {FAVOURED_NICE} (root only): with --load busy, "
        "whether its CPU is what the throws need",
    )
    parser.add_argument(
        "--robust",
        action="store_true",
        help="the planner sends the throws least moved by joint speeds off at release "
        "(gpn-hil-planner --robust) instead of Experiment 1r's",
    )
    parser.add_argument("--results", type=Path, default=Path("report/results.json"))
    parser.add_argument("--json", type=Path, help="also write every row here")
    parser.add_argument(
        "--record", type=Path, metavar="MCAP", help="record the session's every key to this file"
    )
    parser.add_argument(
        "--summarise", type=Path, metavar="JSON", help="print a saved run's rows (--json) again"
    )
    args = parser.parse_args()
    targets = np.array(json.loads(args.results.read_text())["experiments"]["1r"]["targets"])
    if args.summarise:
        describe(json.loads(args.summarise.read_text()), targets, args.wild)
        return
    rows = run(args.column, targets, args.throws, args.load, args.favour, args.robust, args.record)
    describe(rows, targets, args.wild)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
