"""The `gpn-hil` command line."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gpn_hil import shipped

if TYPE_CHECKING:
    from gpn_hil.hil.arm_commands import ArmCommandOutcome
    from gpn_hil.learning.training import TrainingRun
    from gpn_hil.motion.obstacles import ObstacleMap
    from robot_emulator.reality_gap import RealityGap

logger = logging.getLogger(__name__)
# Exit status of a command the operator cancelled with Ctrl-C (the shell's 128 + SIGINT).
EXIT_CANCELLED = 130


def _throw_demo(args: argparse.Namespace) -> int:
    from gpn_hil.cli.plots import plot_throws
    from gpn_hil.motion.trajectory import throw_trajectory
    from gpn_hil.robot.baxter import BaxterModel
    from gpn_hil.throw.forward_model import ForwardModel
    from gpn_hil.throw.policy import PolicyValidationError, sample_valid_policies, validate_policies
    from robot_emulator.world import BaxterEmulator, EmulatorConfig

    model = BaxterModel()
    forward = ForwardModel(model)
    with BaxterEmulator(EmulatorConfig(realtime=args.realtime), model) as emulator:
        if args.policy is not None:
            try:
                policy = validate_policies(np.array(args.policy), model)[0]
            except PolicyValidationError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
            trajectory, release = throw_trajectory(policy, model)
            result = emulator.execute(trajectory, release)
        else:
            # Random valid policies, screened by the forward model for a far forward landing,
            # executed until one does not touch the robot (self-collision or ball on the body).
            rng = np.random.default_rng(args.seed)
            candidates = sample_valid_policies(20_000, model, rng)
            landing = forward.predict(candidates, validate=False).landing
            far = (landing[:, 0] > 0.3) & (np.linalg.norm(landing, axis=1) > args.min_distance)
            for attempt, policy in enumerate(candidates[far][: args.max_tries], start=1):
                trajectory, release = throw_trajectory(policy, model)
                result = emulator.execute(trajectory, release)
                robot_contact = any(c.kind in ("robot-self", "ball-robot") for c in result.contacts)
                if result.landed_on == "floor" and not robot_contact:
                    break
                logger.info("candidate %d touched the robot; next", attempt)
            else:
                print(f"error: no clean forward throw in {args.max_tries} tries", file=sys.stderr)
                return 1
    predicted = forward.predict(policy).landing[0]
    # No monitor stopped the throw, so the gripper let go (`execute` raises otherwise).
    assert result.release_velocity is not None
    path = plot_throws([result], forward.kinematics, Path(args.out), title="gpn-hil throw demo")
    print("policy [θ_T (7), θ̇_T (7), t_T]:", " ".join(f"{v:.4f}" for v in policy))
    print(
        f"release at t = {result.release_time:.3f} s, ball speed "
        f"{np.linalg.norm(result.release_velocity):.2f} m/s"
    )
    if result.landing_point is None:
        print("the ball did not land within the flight time limit")
    else:
        error = np.linalg.norm(result.landing_point - predicted)
        print(
            f"landed on {result.landed_on} at ({result.landing_point[0]:.3f}, "
            f"{result.landing_point[1]:.3f}) m; forward model predicted ({predicted[0]:.3f}, "
            f"{predicted[1]:.3f}) m; difference {100 * error:.1f} cm"
        )
    for contact in result.contacts:
        print(
            f"  contact {contact.kind}: {contact.first} – {contact.second} at {contact.time:.3f} s"
        )
    print(f"wrote {path}")
    return 0


def _add_engine_arguments(parser: argparse.ArgumentParser) -> None:
    from gpn_hil.compute import ENGINES

    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="local",
        help="where the workers run: "
        + "; ".join(f"{name}, {entry.summary}" for name, entry in ENGINES.items())
        + '. Results are the same on either (ray: pip install -e ".[cluster]")',
    )
    parser.add_argument(
        "--address",
        help="ray only: the cluster to join, HOST:PORT of its head (or 'auto' for this "
        "machine's `ray start`); default: a Ray started for this command",
    )


def _engine_refusal(args: argparse.Namespace) -> str | None:
    """Why --engine/--address/--workers cannot run, before any work (None: they can)."""
    from gpn_hil.compute import EngineError, EngineSpec

    try:
        EngineSpec(args.engine, args.workers or 1, args.address)
    except EngineError as exc:
        return str(exc)
    return None


def _collect(args: argparse.Namespace) -> int:
    from gpn_hil.compute import EngineError
    from gpn_hil.learning.collect import CollectConfig, collect, export_repertoire
    from gpn_hil.learning.episodes import DatasetError

    if args.quick:
        config = CollectConfig.quick(seed=args.seed, workers=args.workers)
    else:
        config = CollectConfig(episodes=args.episodes, seed=args.seed, workers=args.workers)
    if config.episodes <= 0 or config.workers <= 0:
        print("error: --episodes and --workers must be positive", file=sys.stderr)
        return 2
    refusal = _engine_refusal(args)
    if refusal:
        print(f"error: {refusal}", file=sys.stderr)
        return 2
    try:
        manifest = collect(args.out, config, engine=args.engine, address=args.address)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    archive, counts, timing = manifest["archive"], manifest["counts"], manifest["timing_s"]
    print(
        f"{counts['episodes']} of {counts['elites']} episodes in {args.out}; archive "
        f"coverage {archive['coverage']:.1%} of {archive['cells']} cells, QD score "
        f"{archive['qd_score']:.0f}, {archive['evaluations']} evaluations; time {timing}"
    )
    if args.export and counts["episodes"] == counts["elites"]:
        print(f"wrote {export_repertoire(args.out, args.export)}")
    return 0


def _figure1(args: argparse.Namespace) -> int:
    from gpn_hil.cli.plots import plot_repertoire
    from gpn_hil.learning.episodes import DatasetError, EpisodeStore
    from gpn_hil.motion.retiming import ThrowRetimer
    from gpn_hil.robot.baxter import BaxterModel
    from gpn_hil.robot.kinematics import ArmKinematics
    from robot_emulator.world import BaxterEmulator

    try:
        if args.dataset:
            episodes = EpisodeStore(args.dataset).load()
            policies, landing = episodes.policies, episodes.landing
        else:
            with np.load(args.repertoire) as data:
                policies, landing = data["policies"], data["landing"]
    except (DatasetError, OSError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    model = BaxterModel()
    retimer = ThrowRetimer(model)
    rng = np.random.default_rng(args.seed)
    chosen = rng.choice(len(policies), size=min(args.examples, len(policies)), replace=False)
    with BaxterEmulator(model=model) as emulator:
        examples = [emulator.execute(*_executable(retimer, policies[i])) for i in chosen]
    path = plot_repertoire(
        landing,
        examples,
        ArmKinematics(model),
        Path(args.out),
        title="gpn-hil QD repertoire (cf. paper Fig. 1)",
    )
    print(f"wrote {path}")
    return 0


def _train(args: argparse.Namespace) -> int:
    from gpn_hil.learning.generative.base import CheckpointError, resolve_device
    from gpn_hil.learning.training import TrainingRun, train

    try:  # before anything is read: a missing GPU is known at once (Ray's are on its nodes)
        if not (args.sweep and args.engine == "ray"):
            resolve_device(args.device)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    settings: dict[str, Any] = {
        "epochs": args.epochs,
        "seed": args.seed,
        "batch_size": args.batch_size,
    }
    # Family-specific settings, given only when asked for (the config's defaults otherwise).
    asked = {
        "generator_steps": args.generator_steps,
        "physics_weight": args.physics_weight,
        "adversarial_loss": args.adversarial_loss,
        "spectral_norm": args.spectral_norm or None,
        "projection": args.projection or None,
        "diversity_weight": args.diversity_weight,
        "range_weight": args.range_weight,
        "feasibility_weight": args.feasibility_weight,
    }
    settings.update({key: value for key, value in asked.items() if value is not None})
    run = TrainingRun(
        model=args.model,
        settings=settings,
        repertoire=args.repertoire,
        out=args.out or "out/gpn.pt",
        device=args.device,
        evaluate_every=args.evaluate_every,
        restart=args.restart,
        created_by="gpn-hil " + " ".join(sys.argv[1:]),
    )
    foreign = [f"--{key.replace('_', '-')}" for key in run.foreign_settings()]
    if foreign:
        print(f"error: {', '.join(foreign)}: not settings of {args.model}", file=sys.stderr)
        return 2
    try:
        run.config()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.sweep:
        return _train_sweep(args, run)
    if args.engine != "local" or args.address or args.workers or args.gpus_per_worker:
        print(
            "error: --engine, --address, --workers and --gpus-per-worker are for --sweep",
            file=sys.stderr,
        )
        return 2
    try:
        trainer = run.trainer()
    except CheckpointError as exc:
        print(f"error: {exc} (or pass --restart to overwrite it)", file=sys.stderr)
        return 2
    if trainer.epoch:
        print(f"resuming {run.out} at epoch {trainer.epoch}")
    result = train(run, trainer=trainer)
    last = result["final"]
    losses = ", ".join(f"{k} {v:.4f}" for k, v in last.items() if k != "epoch")
    print(f"epoch {last['epoch']}: {losses}")
    curve = _training_curve(run, result)
    print(f"wrote {run.out}, {Path(run.out).with_suffix('.json')} and {curve}")
    return 0


def _training_curve(run: TrainingRun, result: dict) -> Path:
    from gpn_hil.cli.plots import plot_training

    return plot_training(
        result["history"],
        Path(run.out).with_suffix(".png"),
        title=f"gpn-hil train --model {run.model}",
        adversarial_loss=result["config"].get("adversarial_loss"),
    )


def _train_sweep(args: argparse.Namespace, base: TrainingRun) -> int:
    from tqdm import tqdm

    from gpn_hil.cli.plots import plot_sweep
    from gpn_hil.compute import EngineError, EngineSpec
    from gpn_hil.files import write_json
    from gpn_hil.learning.generative.base import CheckpointError
    from gpn_hil.learning.training import parse_sweep, run_sweep, sweep_runs

    out = Path(args.out or "out/sweep")
    if args.engine == "ray" and args.device == "cuda" and not args.gpus_per_worker:
        print(
            "error: Ray shows a worker no GPU unless it reserves one: add --gpus-per-worker "
            "(1, or 0.5 for two trials a GPU)",
            file=sys.stderr,
        )
        return 2
    try:
        grid = parse_sweep(args.sweep, args.model)
        runs = sweep_runs(base, grid, out)
        spec = EngineSpec(
            args.engine,
            2 if args.workers is None else args.workers,
            args.address,
            args.gpus_per_worker,
        )
    except (ValueError, TypeError, EngineError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if out.exists() and not out.is_dir():
        print(f"error: --out {out} is a file; a sweep writes a folder", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    print(f"sweep: {len(runs)} trials ({' × '.join(f'{k} {len(v)}' for k, v in grid.items())})")
    trials: list[dict[str, Any]] = []
    try:
        with spec.open() as engine:
            print(f"on {engine.describe()}")
            bar = tqdm(total=len(runs), desc="trials", unit="trial")
            for run, result in run_sweep(engine, runs):
                _training_curve(run, result)
                final = {k: v for k, v in result["final"].items() if k != "epoch"}
                trials.append({"checkpoint": run.out, "settings": run.settings, "final": final})
                bar.update()
            bar.close()
        order = [run.out for run in runs]
        trials.sort(key=lambda trial: order.index(trial["checkpoint"]))
    except CheckpointError as exc:
        print(f"error: {exc} (or pass --restart to overwrite it)", file=sys.stderr)
        return 2
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    summary = {
        "created_by": base.created_by,
        "model": args.model,
        "grid": grid,
        "engine": spec.name,
        "trials": trials,
    }
    write_json(out / "sweep.json", summary)
    figure = plot_sweep(trials, list(grid), out / "sweep.png", title=f"{args.model} sweep")
    for trial in trials:
        shown = ", ".join(f"{k}={trial['settings'][k]}" for k in grid)
        metrics = ", ".join(f"{k} {v:.4f}" for k, v in trial["final"].items())
        print(f"  {shown}: {metrics}")
    print(f"wrote {len(trials)} checkpoints, {out / 'sweep.json'} and {figure}")
    return 0


def _executable(retimer, policy: np.ndarray):
    throw = retimer.retime(policy)
    return throw.trajectory, throw.release_time


def _throw(args: argparse.Namespace) -> int:
    from gpn_hil.cli.plots import plot_attempts
    from gpn_hil.hil.operator import Operator
    from gpn_hil.interface.bus import open_client_session
    from gpn_hil.interface.requests import RequestError, RequestStatus, ThrowRequest
    from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError

    known = None
    if args.known_obstacles:
        try:
            known = ObstacleMap.load(args.known_obstacles)
        except ObstacleMapError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    try:  # the planner's own schema, before anything goes on the network
        ThrowRequest(
            "cli",
            tuple(args.target),
            args.tol,
            args.max_attempts,
            known,
            not args.no_adapt,
            keep_evidence=args.keep_evidence,
        ).checked()
    except RequestError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not args.timeout > 0:
        print(f"error: --timeout must be positive, got {args.timeout}", file=sys.stderr)
        return 2
    print(
        f"throw at ({args.target[0]:+.2f}, {args.target[1]:+.2f}), τ = {args.tol} m, "
        f"at most {args.max_attempts} attempts (Ctrl-C cancels)"
    )
    with open_client_session(args.connect, args.listen) as session:
        operator = Operator(session)
        if args.clear_evidence:
            if not operator.clear_evidence(timeout_s=min(args.timeout, 60.0)):
                print("error: no planner confirmed clearing its kept evidence", file=sys.stderr)
                operator.close()
                return 1
            print("cleared the obstacle evidence the planner kept")
        try:
            result, attempts = operator.throw(
                args.target,
                args.tol,
                args.max_attempts,
                known,
                adapt=not args.no_adapt,
                on_attempt=lambda a: print(a.summary(), flush=True),
                timeout_s=args.timeout,
                keep_evidence=args.keep_evidence,
            )
        except KeyboardInterrupt:  # a second Ctrl-C, while waiting for the cancel's answer
            print("interrupted: the cancel was sent, its answer not waited for", file=sys.stderr)
            operator.close()
            return EXIT_CANCELLED
        evidence = operator.evidence
        operator.close()
    if evidence is not None and (evidence.regions or evidence.notes):
        kept = " (kept for later requests)" if evidence.kept else ""
        print(f"obstacle evidence{kept}:")
        print("\n".join(evidence.summary()))
    if not attempts:  # refused, or nothing was planned: no picture to draw (or overwrite)
        print(f"{result.status.upper()}: {result.reason}; nothing thrown, no PNG written")
        return EXIT_CANCELLED if result.status == RequestStatus.CANCELLED else 1
    path = plot_attempts(
        np.asarray(args.target),
        args.tol,
        attempts,
        Path(args.out),
        obstacles=tuple(known.obstacles) if known else (),
        evidence=evidence,
        result=result,
    )
    if result.status == RequestStatus.HIT:
        print(f"HIT on attempt {result.hit_attempt} of {args.max_attempts}; wrote {path}")
        return 0
    print(f"{result.status.upper()}: {result.reason}; wrote {path}")
    return EXIT_CANCELLED if result.status == RequestStatus.CANCELLED else 1


def _estop(args: argparse.Namespace) -> int:
    from gpn_hil.hil.arm_commands import ArmCommands
    from gpn_hil.interface.bus import open_client_session

    with open_client_session(args.connect, args.listen) as session, ArmCommands(session) as arm:
        outcome = arm.release(args.timeout) if args.release else arm.estop(args.timeout)
    return _report(outcome)


def _report(outcome: ArmCommandOutcome) -> int:
    """Print an `ArmCommandOutcome` (an error on stderr); the exit status: 0 when confirmed."""
    if outcome.confirmed:
        print(outcome.message)
        return 0
    print(f"error: {outcome.message}", file=sys.stderr)
    return 1


def _up(args: argparse.Namespace) -> int:
    from gpn_hil.drivers import BACKENDS
    from gpn_hil.hil.stack import DaemonError, local_stack
    from gpn_hil.interface.lifecycle import stop_on_signals, wait_until_stopped

    stop = stop_on_signals()
    try:
        if args.fast and BACKENDS[args.backend].wire_robot:
            print("error: --fast is for the in-process emulator backend only", file=sys.stderr)
            return 2
        gap = _reality_gap(args)
        if isinstance(gap, str):
            print(f"error: {gap}", file=sys.stderr)
            return 2
        world = _world(args)
        if isinstance(world, str):
            print(f"error: {world}", file=sys.stderr)
            return 2
        if args.console and not 1 <= args.console_port <= 65535:
            port = args.console_port
            print(f"error: --console-port must be 1…65535, got {port}", file=sys.stderr)
            return 2
        # One folder per bring-up, so a later run never overwrites the logs of an earlier one.
        logs = Path(args.log_dir) / time.strftime("%Y%m%d-%H%M%S")
        with local_stack(
            args.endpoint,
            fast=args.fast,
            model=args.model,
            echo=args.verbose,
            backend=args.backend,
            robust=args.robust,
            reality_gap=gap.to_config() if gap is not None else None,
            console_port=args.console_port if args.console else None,
            log_dir=logs,
        ):
            if world is not None:  # before "stack up": the world is part of the bring-up
                _place_world(args.endpoint, world)
            robot = ", the emulated robot on its wire" if BACKENDS[args.backend].wire_robot else ""
            print(
                f"stack up on {args.endpoint}: router{robot}, gpn-hil-driver ({args.backend}), "
                "gpn-hil-tracker, gpn-hil-planner"
                + (" (robust)" if args.robust else "")
                + ". Ctrl-C stops it."
            )
            if gap is not None:
                print(gap.describe())
            if world is not None:
                print(f"world: {len(world.obstacles)} boxes from {args.world} placed")
            print(f"logs: {logs}/ (one file per process; -v also echoes them here)")
            if args.console:
                print(f"console: http://127.0.0.1:{args.console_port} (open it in a browser)")
            print(f"try: gpn-hil throw --target 1.0 -0.8 --connect {args.endpoint}", flush=True)
            wait_until_stopped(stop)
    except (DaemonError, ConnectionError) as exc:  # a daemon did not come up; a map refused
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print("stack stopped")
    return 0


def _world(args: argparse.Namespace) -> ObstacleMap | str | None:
    """The `up --world` map, checked as the driver checks it (None: not asked for), or the
    error to print."""
    if args.world is None:
        return None
    from gpn_hil.drivers import BACKENDS
    from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError, check_world_map

    if BACKENDS[args.backend].wire_robot:
        return (
            f"--world is for the emulated world; the {args.backend} backend drives a real arm, "
            "whose obstacles are physical (tell the planner with gpn-hil throw "
            "--known-obstacles)"
        )
    try:
        return check_world_map(ObstacleMap.load(args.world), args.world)
    except ObstacleMapError as exc:
        return str(exc)


def _place_world(endpoint: str, world: ObstacleMap) -> None:
    from gpn_hil.hil.operator import Operator
    from gpn_hil.interface.bus import open_session

    with open_session(connect=[endpoint]) as session:
        operator = Operator(session)
        try:
            operator.place_obstacles(world)
        finally:
            operator.close()


def _console(args: argparse.Namespace) -> int:
    from gpn_hil.console.__main__ import serve

    return serve(args)


def _reality_gap(args: argparse.Namespace) -> RealityGap | str | None:
    """The `up --reality-gap` value as a gap (None: not asked for), or the error to print."""
    if args.reality_gap is None:
        return None
    from robot_emulator.reality_gap import RealityGap

    try:
        return RealityGap.from_spec(args.reality_gap, "--reality-gap")
    except ValueError as exc:
        return str(exc)


def _home(args: argparse.Namespace) -> int:
    from gpn_hil.hil.arm_commands import ArmCommands
    from gpn_hil.interface.bus import open_client_session

    with open_client_session(args.connect, args.listen) as session, ArmCommands(session) as arm:
        return _report(arm.home(args.timeout))


def _demo(args: argparse.Namespace) -> int:
    from gpn_hil.cli.demo import run_demo

    return run_demo(Path(args.out), fast=args.fast, model=args.model, seed=args.seed)


def _record(args: argparse.Namespace) -> int:
    from gpn_hil.hil.recording import Recorder
    from gpn_hil.interface.bus import open_client_session
    from gpn_hil.interface.lifecycle import stop_on_signals, wait_until_stopped

    stop = stop_on_signals()
    printing = threading.Lock()

    def first(key: str) -> None:
        # Each key's subscriber calls this on its own thread: unlocked, two prints interleaved
        # into one line ("…/throwfirst message on /planner/heartbeat").
        with printing:
            print(f"first message on /{key}", flush=True)

    with open_client_session(args.connect, args.listen) as session:
        recorder = Recorder(session, args.out, on_first=first)
        print(f"recording every contract key to {args.out}; Ctrl-C stops", flush=True)
        wait_until_stopped(stop, args.duration)
        path = recorder.close()
    total = sum(recorder.counts.values())
    print(f"wrote {path}: {total} messages on {len(recorder.counts)} keys")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from gpn_hil.hil.recording import replay
    from gpn_hil.interface.bus import open_client_session

    if not Path(args.file).is_file():
        print(
            f"error: {args.file} does not exist (record one with gpn-hil record)", file=sys.stderr
        )
        return 2
    with open_client_session(args.connect, args.listen) as session:
        time.sleep(0.5)  # let subscribers of the replayed keys connect
        count = replay(session, args.file, args.speed, commands=args.with_commands)
    print(f"replayed {count} messages from {args.file}")
    return 0


# The folder of the committed experiment report (relative to the repository root, where the
# full run is made).
COMMITTED_REPORT = "report"


def _experiment(args: argparse.Namespace) -> int:
    from gpn_hil.compute import EngineError
    from gpn_hil.experiments import EXPERIMENTS
    from gpn_hil.experiments.runner import run_experiments
    from gpn_hil.experiments.settings import ExperimentSettings, SettingsError

    overrides: dict[str, Any] = {
        name: value
        for name, value in (
            ("grid", args.grid),
            ("throws", args.throws),
            ("pool", args.pool),
            ("maps", args.maps),
            ("walls", args.walls),
            ("ks", tuple(args.k) if args.k else None),
            ("taus", tuple(args.tau) if args.tau else None),
            (
                "occlusion_rates",
                tuple(round(p / 100, 6) for p in args.occlusion) if args.occlusion else None,
            ),
            ("seed", args.seed),
            ("workers", args.workers),
        )
        if value is not None
    }
    try:
        settings = (
            ExperimentSettings.quick(**overrides) if args.quick else ExperimentSettings(**overrides)
        )
    except SettingsError as error:
        print(f"gpn-hil experiment: refused before any work: {error}", file=sys.stderr)
        return 2
    partial = args.quick or args.name != "all" or set(overrides) - {"workers"}
    if partial and Path(args.out).resolve() == Path(COMMITTED_REPORT).resolve():
        print(
            f"gpn-hil experiment: refused before any work: {COMMITTED_REPORT}/ holds the "
            "committed report, written only by the full run (gpn-hil experiment all --out "
            f"{COMMITTED_REPORT}); a quick, single or changed run would replace it in part. "
            "Leave --out at its default (out/report) or name another folder.",
            file=sys.stderr,
        )
        return 2
    refusal = _engine_refusal(args)
    if refusal:
        print(f"gpn-hil experiment: refused before any work: {refusal}", file=sys.stderr)
        return 2
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    command = "gpn-hil experiment " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else [args.name])
    try:
        results = run_experiments(
            names,
            settings,
            args.out,
            command,
            progress=not args.no_progress,
            engine=args.engine,
            address=args.address,
        )
    except EngineError as exc:
        print(f"gpn-hil experiment: {exc}", file=sys.stderr)
        return 1
    for name, result in results.items():
        print(f"Experiment {name} ({result['wall_s']:.0f} s):")
        for claim in result["claims"]:
            verdict = {True: "agrees", False: "DIFFERS", None: "-"}[claim["agrees"]]
            print(f"  [{verdict}] {claim['paper']}: {claim['result']}")
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `gpn-hil` and its subcommands."""
    from gpn_hil.drivers import BACKENDS
    from gpn_hil.experiments import EXPERIMENTS
    from gpn_hil.learning.generative import FAMILIES

    parser = argparse.ArgumentParser(
        prog="gpn-hil",
        description=(
            "Hardware-in-the-loop stack for Generative Policy Networks: an emulated Baxter "
            "learns and executes diverse ball throws (Jegorova, Doncieux, Hospedales)."
        ),
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser(
        "throw-demo",
        help="execute one throw in the pybullet Baxter emulator and plot it",
        description=(
            "Execute one throw in the headless pybullet Baxter emulator: the Eq. 3 cubic from the "
            "start pose to the release state, a ruckig follow-through, release, flight to the "
            "floor. Prints the landing point next to the forward model's prediction and saves a "
            "PNG of the end-effector and ball trajectories."
        ),
    )
    demo.add_argument(
        "--policy",
        type=float,
        nargs=15,
        metavar="V",
        help="the 15 numbers θ_T (7 rad), θ̇_T (7 rad/s), t_T (s); default: a random valid "
        "policy (see --seed) that throws forward without touching the robot",
    )
    demo.add_argument(
        "--min-distance",
        type=float,
        default=1.5,
        help="for a random policy: land at least this far from the robot, m (default 1.5)",
    )
    demo.add_argument("--seed", type=int, default=0, help="seed of the random policy (default 0)")
    demo.add_argument(
        "--max-tries", type=int, default=200, help="candidates to execute (default 200)"
    )
    demo.add_argument(
        "--out", default="out/throw_demo.png", help="PNG to write (default out/throw_demo.png)"
    )
    demo.add_argument(
        "--realtime", action="store_true", help="pace the simulation to the wall clock"
    )
    demo.set_defaults(handler=_throw_demo)

    collect = sub.add_parser(
        "collect",
        help="QD search for a repertoire of throws, each executed in the emulator",
        description=(
            "Quality-diversity search (CMA-MAE, pyribs) over 15-D throw policies inside Baxter's "
            "limits, keeping throws that ruckig can retime and python-fcl finds collision-free; "
            "measures: landing x, y, apex height, heading offset. Every kept throw is then "
            "executed in the pybullet emulator on all workers and stored, shard by shard, in a "
            "versioned dataset. Interrupt it at any time: rerunning the same command resumes. "
            "--engine ray runs the workers on a Ray cluster (docs/cluster.md): the dataset is "
            "bit-identical to a local run's, and a worker lost mid-run is replaced."
        ),
    )
    collect.add_argument("--out", default="out/repertoire", help="dataset directory")
    collect.add_argument("--episodes", type=int, default=15_000, help="throws to keep (15000)")
    collect.add_argument("--seed", type=int, default=0, help="seed of the whole collection (0)")
    collect.add_argument(
        "--workers", type=int, default=2, help="emulator processes or Ray actors (2)"
    )
    _add_engine_arguments(collect)
    collect.add_argument("--quick", action="store_true", help="a small collection (~1 minute)")
    collect.add_argument(
        "--export", metavar="NPZ", help="when complete, also write the compact repertoire here"
    )
    collect.set_defaults(handler=_collect)

    figure = sub.add_parser(
        "figure1",
        help="plot the repertoire like the paper's Fig. 1",
        description=(
            "Heat map of landing points (50×50 bins) and example arm/ball/landing trajectories "
            "re-executed in the emulator, from the shipped repertoire or a collected dataset."
        ),
    )
    figure.add_argument(
        "--repertoire",
        default=str(shipped.REPERTOIRE),
        help="compact repertoire .npz (default: the one shipped)",
    )
    figure.add_argument("--dataset", help="a collected dataset directory instead")
    figure.add_argument("--examples", type=int, default=12, help="example throws to draw (12)")
    figure.add_argument("--seed", type=int, default=0, help="which examples (0)")
    figure.add_argument("--out", default="out/figure1.png", help="PNG to write")
    figure.set_defaults(handler=_figure1)

    train = sub.add_parser(
        "train",
        help="train the GPN, p(policy | landing point), on a repertoire",
        description=(
            "Train a generative policy model on a repertoire's policies and landing points. "
            "--model gpn (default) is the paper's conditional GAN (Eq. 2): Adam lr 2e-4, batch "
            "250, 1000 epochs, 20 generator updates per discriminator update. --model flow is "
            "conditional flow matching over the same policies (Adam lr 1e-3, batch 250, 1000 "
            "epochs), sampled through the same interface. Checkpoints are written atomically "
            "every 50 epochs; rerunning the same command resumes from the checkpoint."
        ),
    )
    train.add_argument(
        "--model",
        choices=FAMILIES,
        default="gpn",
        help="generator family: "
        + "; ".join(f"{name}, {entry.summary}" for name, entry in FAMILIES.items()),
    )
    train.add_argument(
        "--repertoire",
        default=str(shipped.REPERTOIRE),
        help="compact repertoire .npz (default: the one shipped)",
    )
    train.add_argument(
        "--out",
        help="checkpoint to write (out/gpn.pt); with --sweep, the folder of the trials' "
        "checkpoints (out/sweep)",
    )
    train.add_argument("--epochs", type=int, default=1000, help="total epochs (1000)")
    train.add_argument("--batch-size", type=int, default=250, help="batch size (250)")
    train.add_argument(
        "--generator-steps",
        type=int,
        help="gpn only: generator updates per discriminator update (default: the paper's 20)",
    )
    train.add_argument(
        "--physics-weight",
        type=float,
        help="gpn only: weight of the policy's forward-model landing error ‖f(G(z, c)) − c‖, m "
        "(default 0: the paper's Eq. 2)",
    )
    train.add_argument(
        "--adversarial-loss", choices=("bce", "hinge"), help="gpn only: default bce (the paper's)"
    )
    train.add_argument("--spectral-norm", action="store_true", help="gpn only: spectral norm in D")
    train.add_argument(
        "--diversity-weight",
        type=float,
        help="gpn only: weight of the mode-seeking term that keeps two noises for one target "
        "apart (default 0: off; beyond the paper)",
    )
    train.add_argument(
        "--range-weight",
        type=float,
        help="gpn only: weight of the joint-range shortfall of the throws' approach and "
        "follow-through, rad² (default 0: off; beyond the paper)",
    )
    train.add_argument(
        "--feasibility-weight",
        type=float,
        help="gpn only: weight of the refiner's range and body-clearance shortfall of the "
        "throws (within 0.05 rad of the joint range, 5 mm of the torso or pedestal), with its "
        "analytic gradients (default 0: off; beyond the paper)",
    )
    train.add_argument(
        "--projection",
        action="store_true",
        help="gpn only: end the generator in the landing projection (release velocities moved "
        "to the nearest that land on c, differentiably; beyond the paper)",
    )
    train.add_argument(
        "--evaluate-every",
        type=int,
        default=25,
        help="epochs between evaluations of landing RMSE and diversity by the forward model, "
        "drawn in the training-curve PNG beside the checkpoint (25; 0: none)",
    )
    train.add_argument("--seed", type=int, default=0, help="seed (0)")
    train.add_argument(
        "--device",
        choices=("cpu", "cuda", "auto"),
        default="cpu",
        help="where torch trains: cpu (default; reproduces the shipped models bit for bit), "
        "cuda, or auto (cuda where torch sees a GPU, else cpu). A GPU run is deterministic on "
        "that GPU but not equal to a CPU run, and resumes only on a GPU; its checkpoint loads "
        "anywhere",
    )
    train.add_argument("--restart", action="store_true", help="ignore an existing checkpoint")
    train.add_argument(
        "--sweep",
        action="append",
        metavar="NAME=V1,V2,...",
        help="train one model per combination of these settings (repeatable: --sweep "
        "seed=0,1,2 --sweep physics_weight=0,1 is 6 trials), one trial per worker; each "
        "trains on one torch thread and writes OUT/<settings>.pt, its record and curve; "
        "OUT/sweep.json and sweep.png compare them. A rerun resumes unfinished trials",
    )
    train.add_argument(
        "--workers", type=int, help="--sweep only: trials run at once, processes or Ray actors (2)"
    )
    _add_engine_arguments(train)
    train.add_argument(
        "--gpus-per-worker",
        type=float,
        default=0.0,
        help="--sweep --engine ray only: GPUs each trial reserves, so that --device cuda/auto "
        "finds one (Ray hides GPUs from workers that reserve none; default 0: CPU trials)",
    )
    train.set_defaults(handler=_train)

    from gpn_hil.interface.bus import add_endpoint_arguments

    throw = sub.add_parser(
        "throw",
        help="ask the running planner for a throw and watch it retry until it hits",
        description=(
            "Send a throw request to the running stack (gpn-hil up, or daemons on several "
            "hosts): the planner samples, filters, executes and retries with new samples until "
            "the tracker sees the ball land within the tolerance or the attempts run out. Every "
            "attempt is printed as it happens; then the obstacle regions the planner inferred from "
            "blocked balls and robot collisions (and how many candidates each excluded); a PNG "
            "of the attempts and regions is written at the end. "
            "Ctrl-C cancels the request: the planner makes no further attempt and a throw in "
            "flight stops within 0.25 s. Exit status 0 on a hit, 1 on a miss or error, 2 for "
            "arguments the planner would refuse (checked before anything is sent), 3 when no "
            "stack answers, 130 when cancelled."
        ),
    )
    throw.add_argument("--target", type=float, nargs=2, required=True, metavar=("X", "Y"))
    throw.add_argument("--tol", type=float, default=0.1, help="tolerance τ, m (0.1)")
    throw.add_argument("--max-attempts", type=int, default=10, help="attempt budget (10)")
    throw.add_argument(
        "--known-obstacles", help="obstacle map JSON the planner may check candidates against"
    )
    throw.add_argument(
        "--no-adapt",
        action="store_true",
        help="do not shift the condition by the observed miss (the paper's plain resampling)",
    )
    throw.add_argument(
        "--keep-evidence",
        action="store_true",
        help="start from the obstacle regions the planner inferred for earlier such requests and "
        "keep this one's for later ones (default: this request's evidence is its own)",
    )
    throw.add_argument(
        "--clear-evidence",
        action="store_true",
        help="first empty the obstacle regions the planner kept (planner/evidence/clear)",
    )
    throw.add_argument("--out", default="out/throw.png", help="PNG of the attempts")
    throw.add_argument("--timeout", type=float, default=600.0, help="s to wait for the result")
    add_endpoint_arguments(throw, client=True)
    throw.set_defaults(handler=_throw)

    up = sub.add_parser(
        "up",
        help="start router, arm driver (emulator), tracker and planner locally until Ctrl-C",
        description=(
            "Bring the whole stack up on this machine: a zenoh router on --endpoint and the "
            "three daemons connected to it. Ctrl-C shuts every process down cleanly."
        ),
    )
    up.add_argument("--endpoint", default="tcp/127.0.0.1:7447", help="router endpoint")
    up.add_argument("--fast", action="store_true", help="emulator faster than real time")
    up.add_argument("--model", help="generative model checkpoint for the planner")
    up.add_argument(
        "--robust",
        action="store_true",
        help="the planner sends, of its candidates on the target, the throw least moved by "
        "joint speeds off at release (gpn-hil-planner --robust): for a Baxter in POSITION mode",
    )
    up.add_argument(
        "--backend",
        choices=BACKENDS,
        default="emulator",
        help="arm driver backend ("
        + "; ".join(f"{name}: {backend.summary}" for name, backend in BACKENDS.items())
        + "); a real-arm backend drives the pybullet Baxter impersonating that robot on its "
        "own wire protocol (real time)",
    )
    up.add_argument(
        "--reality-gap",
        nargs="?",
        const="baxter",
        metavar="PRESET|JSON",
        help="switch on the emulated arm's seeded reality gap (release delay and jitter, joint "
        "velocity error at release, ball slip, air drag, joint offsets), for the in-process "
        "emulator and the impersonated real arms alike: alone or 'baxter' for the Baxter "
        "preset, or a JSON object of its settings, e.g. '{\"seed\": 3}'. Off by default",
    )
    up.add_argument(
        "--log-dir",
        default="out/logs",
        help="each process's log goes to DIR/<date-time>/<process>.log (default out/logs)",
    )
    up.add_argument(
        "--world",
        metavar="FILE",
        help="obstacle map JSON (gpn-hil/obstacle-map, as --known-obstacles) to place in the "
        "emulated world once the stack is up; the planner is not told of it. Boxes on the "
        "robot's base are refused. At run time, world/obstacles replaces the world's boxes",
    )
    up.add_argument(
        "--console",
        action="store_true",
        help="also serve the operator console (gpn-hil console) on --console-port",
    )
    up.add_argument("--console-port", type=int, default=8080, help="console port (8080)")
    up.set_defaults(handler=_up)

    from gpn_hil.console.__main__ import build_parser as console_parser

    console = sub.add_parser(
        "console",
        parents=[console_parser()],
        add_help=False,
        conflict_handler="resolve",
        help="serve the operator console: a live 3-D view of the stack with its controls",
        description=console_parser().description,
    )
    console.set_defaults(handler=_console)

    home = sub.add_parser(
        "home",
        help="drive the arm to the start pose (after a stopped throw on a real arm)",
        description=(
            "Send robot/right_arm/home: an idle driver drives the arm to the start pose, where "
            "every throw starts. The router lets only user 'planner' send it. Waits for the "
            "driver to be idle again; exit status 0 when it is back at the start pose."
        ),
    )
    home.add_argument("--timeout", type=float, default=30.0, help="s to wait (30)")
    add_endpoint_arguments(home, client=True)
    home.set_defaults(handler=_home)

    estop = sub.add_parser(
        "estop",
        help="engage the arm's e-stop now (--release: release it)",
        description=(
            "Put true on robot/estop: the driver holds the arm at once and refuses every "
            "command until the e-stop is released. Any user may engage it; --release (an Empty "
            "on robot/estop/release) is granted by the router only to users 'planner' and "
            "'admin'. Waits for the driver's status to confirm; exit status 0 when it does, 1 "
            "when it does not, 3 when no stack answers."
        ),
    )
    estop.add_argument("--release", action="store_true", help="release the e-stop instead")
    estop.add_argument("--timeout", type=float, default=5.0, help="s to wait (5)")
    add_endpoint_arguments(estop, client=True)
    estop.set_defaults(handler=_estop)

    demo_stack = sub.add_parser(
        "demo",
        help="the main job: bring the stack up, throw at targets around a wall, print outcomes",
        description=(
            "Bring the stack up locally (emulated Baxter, emulated OptiTrack, planner with the "
            "shipped model), place a wall, throw at a few targets (one in the open, one behind "
            "the wall unknown to the planner, the same with the wall known), print every "
            "attempt and the outcome, write a PNG per target, and shut the stack down."
        ),
    )
    demo_stack.add_argument("--out", default="out/demo", help="folder for the PNGs")
    demo_stack.add_argument("--fast", action="store_true", help="emulator faster than real time")
    demo_stack.add_argument("--model", help="generative model checkpoint for the planner")
    demo_stack.add_argument("--seed", type=int, default=0, help="planner sampling seed (0)")
    demo_stack.set_defaults(handler=_demo)

    record = sub.add_parser(
        "record",
        help="record every contract key of a running session to MCAP",
        description=(
            "Record the session's traffic (joint states, throws, ground truth, mocap frames, "
            "landing events, requests, attempts, results, ...) to an MCAP file that opens in "
            "standard robotics viewers (ROS 2 schemas, CDR). Prints a line when it records and "
            "one per topic at its first message. Stops on Ctrl-C or --duration."
        ),
    )
    record.add_argument("--out", default="out/session.mcap", help="MCAP file to write")
    record.add_argument("--duration", type=float, help="stop after this many seconds")
    add_endpoint_arguments(record, client=True)
    record.set_defaults(handler=_record)

    replay_parser = sub.add_parser(
        "replay",
        help="put a recorded MCAP session back on the bus at its recorded pace",
        description="Replay an MCAP recording of gpn-hil record onto the same keys: the "
        "streams and answers only, unless --with-commands.",
    )
    replay_parser.add_argument("file", help="MCAP file written by gpn-hil record")
    replay_parser.add_argument("--speed", type=float, default=1.0, help="time factor (1.0)")
    replay_parser.add_argument(
        "--with-commands",
        action="store_true",
        help="also replay the command keys (throws, heartbeats, home, e-stop and its release, "
        "requests, cancels, obstacle maps), which act on a live stack; left out by default",
    )
    add_endpoint_arguments(replay_parser, client=True)
    replay_parser.set_defaults(handler=_replay)

    experiment = sub.add_parser(
        "experiment",
        help="reproduce the paper's experiments 1-4 in the emulator and write a report",
        description=(
            "Run the paper's section IV experiments on this stack's emulator and write "
            "OUT/report.md (a 'paper's claim | this stack's result' table per experiment), the "
            "figures (PNG) and OUT/results.json with every number. 1: conditional throwing "
            "(Figs. 2-3), with held-out targets in dense and sparse parts of the repertoire; "
            "1r: Fig. 2's 'real Baxter' column, the grid thrown 3 times per target through "
            "running HIL stacks (the live planner, the Baxter ROS 1 wire with the reality gap, "
            "the tracker; real time, about 15 min); 2: random occlusions, "
            "SuccessesProportion(k, tau) (Fig. 4); 3: a wall between robot and target, seven "
            "methods (Fig. 5); 4: a target every repertoire throw is "
            "blocked from, with an oracle search over the policy box (Fig. 6). Methods: QD "
            "lookup, the GPN (gpn_hil/data/gpn_feasible.pt), GPN+R (its samples refined onto "
            "the target, clear of known obstacles), flow, flow+P (flow through the landing "
            "projection), and in 3 KDE and BayesOpt. Experiments 1-3 run under the paper's raw "
            "protocol and the live planner's filtered one. Finished stages are cached in "
            "OUT/cache: an interrupted run resumes. Defaults are the paper's sizes."
        ),
    )
    experiment.add_argument(
        "name", choices=[*EXPERIMENTS, "all"], help="which experiment ('all': every one)"
    )
    experiment.add_argument(
        "--quick",
        action="store_true",
        help="a reduced run (2x2 grid, 3 throws, 20 maps, 400 oracle starts, 1r through 2 "
        "stacks once)",
    )
    experiment.add_argument(
        "--out",
        default="out/report",
        help="report folder (default: out/report; `--out report` rewrites the committed report)",
    )
    experiment.add_argument("--grid", type=int, help="targets per side of the grid (paper: 5)")
    experiment.add_argument("--throws", type=int, help="throws per target (paper: 10)")
    experiment.add_argument("--pool", type=int, help="candidates the planner protocol ranks (64)")
    experiment.add_argument("--maps", type=int, help="obstacle maps per occlusion rate (1000)")
    experiment.add_argument("--walls", type=int, help="goal/wall setups of experiment 3 (4)")
    experiment.add_argument("--k", type=int, nargs="+", help="minimum hits k (paper: 1..9)")
    experiment.add_argument("--tau", type=float, nargs="+", help="hit radii, m (0, 0.1, .., 1)")
    experiment.add_argument(
        "--occlusion",
        type=float,
        nargs="+",
        metavar="PERCENT",
        help="occlusion rates in percent (1..8)",
    )
    experiment.add_argument("--seed", type=int, help="seed of every draw (0)")
    experiment.add_argument("--workers", type=int, help="emulator processes or Ray actors (2)")
    _add_engine_arguments(experiment)
    experiment.add_argument("--no-progress", action="store_true", help="no progress bars")
    experiment.set_defaults(handler=_experiment)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `gpn-hil` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.command is None:
        parser.print_help()
        return 0
    from gpn_hil.interface.bus import EXIT_NO_STACK, NoStackError

    try:
        return args.handler(args)
    except NoStackError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_NO_STACK
