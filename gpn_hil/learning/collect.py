"""`gpn-hil collect`: QD search, then every elite executed in the emulator into an episode dataset.

Two phases, both resumable. The search runs until the archive holds the requested number of
valid throws (or its iteration budget ends) and writes `elites.npz` atomically; a rerun with the
same settings reuses it. The execution phase runs the elites through the pybullet emulator a
shard at a time (`gpn_hil.learning.episodes`), skipping shards already written.

Both phases run on an engine's workers (`gpn_hil.compute`: local processes or Ray actors): each
QD round's candidates are evaluated in fixed chunks of `EVALUATION_CHUNK`, and each elite is
executed as one task. Results come back in order and every evaluation is a pure function of its
candidate, so a collection is bit-identical on any engine with any number of workers.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from gpn_hil.compute import Engine, EngineSpec
from gpn_hil.files import write_json
from gpn_hil.learning.episodes import (
    ARM_SAMPLES,
    BALL_WAYPOINTS,
    DatasetError,
    EpisodeStore,
    save_npz,
)
from gpn_hil.learning.qd_search import Evaluation, QDSearch, SearchConfig, ThrowEvaluator
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.provenance import code_version
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.policy import sample_valid_policies

if TYPE_CHECKING:
    from robot_emulator.world import BaxterEmulator, ThrowResult

logger = logging.getLogger(__name__)

# QD candidates a worker evaluates per task: fixed, so that no result depends on the workers.
EVALUATION_CHUNK = 32


@dataclass(frozen=True)
class CollectConfig:
    """What to collect.

    Attributes:
        episodes: how many valid throws the search must find (all are executed).
        seed: seeds the search (and so the whole dataset).
        shard_size: episodes per shard file.
        workers: emulator processes (local) or actors (Ray); not part of the identity, any
            number gives the same dataset.
        search: QD settings; its iteration count is an upper bound.
    """

    episodes: int = 15_000
    seed: int = 0
    shard_size: int = 250
    workers: int = 2
    search: SearchConfig = field(default_factory=SearchConfig)

    @classmethod
    def quick(cls, seed: int = 0, workers: int = 2) -> CollectConfig:
        """A small collection for tests and smoke runs (about a minute)."""
        search = SearchConfig(cells=(12, 12, 3, 3), emitters=4, batch_size=24, iterations=40)
        return cls(episodes=120, seed=seed, shard_size=40, workers=workers, search=search)

    def identity(self) -> dict:
        """The settings a resumed collection must share with the one it continues."""
        return {
            "episodes": self.episodes,
            "seed": self.seed,
            "shard_size": self.shard_size,
            "search": replace(self.search, seed=self.seed).to_dict(),
        }


def _search(config: CollectConfig, engine: Engine, progress: bool) -> tuple[dict, dict]:
    model = BaxterModel()
    evaluator = ThrowEvaluator(model)
    rng = np.random.default_rng(config.seed)
    # Start the emitters from valid throws found by plain random sampling.
    candidates = sample_valid_policies(400, model, rng)
    evaluation = evaluator.evaluate(evaluator.to_solutions(candidates))
    if not evaluation.valid.any():
        raise RuntimeError("no valid random throw to start the search from")
    search = QDSearch(model, replace(config.search, seed=config.seed), candidates[evaluation.valid])
    bar = tqdm(
        total=config.episodes, desc="QD search (elites)", disable=not progress, mininterval=1.0
    )

    def evaluate(solutions: np.ndarray) -> Evaluation:
        chunks = [
            solutions[i : i + EVALUATION_CHUNK] for i in range(0, len(solutions), EVALUATION_CHUNK)
        ]
        return Evaluation.concatenate(list(engine.map(evaluate_candidates, chunks)))

    for _ in range(config.search.iterations):
        search.step(evaluate)
        bar.n = min(search.elite_count(), config.episodes)
        bar.set_postfix(valid=f"{search.valid_share():.0%}", evals=search.evaluations)
        bar.refresh()
        if search.elite_count() >= config.episodes:
            break
    bar.close()
    elites, stats = search.elites(), search.stats()
    if len(elites["policies"]) < config.episodes:
        logger.warning(
            "the search found %d of %d requested throws", len(elites["policies"]), config.episodes
        )
    # Keep the requested number, spread over the archive: every k-th cell in cell order.
    spread = np.linspace(
        0, len(elites["policies"]) - 1, min(config.episodes, len(elites["policies"]))
    )
    keep = np.unique(np.round(spread).astype(int))
    return {k: v[keep] for k, v in elites.items()}, stats


_worker: dict = {}


def start_emulator_worker() -> None:
    """Worker setup: this process's own retimer and emulator, for `execute_episode`."""
    from robot_emulator.world import BaxterEmulator

    model = BaxterModel()
    _worker.update(model=model, retimer=ThrowRetimer(model), emulator=BaxterEmulator(model=model))


def evaluate_candidates(solutions: np.ndarray) -> Evaluation:
    """(N, 15) normalised QD candidates evaluated in this worker (`ThrowEvaluator.evaluate`)."""
    if "evaluator" not in _worker:
        _worker["evaluator"] = ThrowEvaluator(_worker["model"])
    evaluation: Evaluation = _worker["evaluator"].evaluate(solutions)
    return evaluation


def _resample(times: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    grid = np.linspace(times[0], times[-1], count)
    return np.column_stack([np.interp(grid, times, values[:, j]) for j in range(values.shape[1])])


def ball_waypoints(result: ThrowResult) -> np.ndarray:
    """(32, 3) the ball's flight from release to touchdown (or its last sample), equally spaced
    in time: the waypoints of the paper's diversity measure."""
    ball_t, ball_p = result.ball_times, result.ball_positions
    if result.landing_point is not None:  # end the flight at touchdown
        assert result.landing_time is not None  # set together with landing_point
        ball_t = np.append(ball_t[ball_t < result.landing_time], result.landing_time)
        end = np.array([*result.landing_point, result.ball_positions[-1, 2]])
        ball_p = np.vstack([ball_p[: len(ball_t) - 1], end])
    return _resample(ball_t, ball_p, BALL_WAYPOINTS)


def execute_episode(policy: np.ndarray) -> dict[str, np.ndarray]:
    """Retime and execute one policy in this worker's emulator; the episode's fields."""
    throw = _worker["retimer"].retime(policy)
    result = _worker["emulator"].execute(throw.trajectory, throw.release_time)
    landed = result.landing_point is not None
    return {
        "landing": result.landing_point if landed else np.full(2, np.nan),
        "landed_on": result.landed_on,
        "contacts": ";".join(sorted({c.kind for c in result.contacts})),
        "release_time": result.release_time,
        "landing_time": result.landing_time if landed else np.nan,
        "arm_times": np.linspace(0.0, result.arm_times[-1], ARM_SAMPLES),
        "arm_positions": _resample(result.arm_times, result.arm_positions, ARM_SAMPLES),
        "ball_positions": ball_waypoints(result),
    }


def _stack(index: np.ndarray, episodes: list[dict]) -> dict[str, np.ndarray]:
    arrays = {name: np.array([e[name] for e in episodes]) for name in episodes[0]}
    for name in ("arm_positions", "ball_positions"):
        arrays[name] = arrays[name].astype(np.float32)
    return {"index": index, **arrays}


def collect(
    out: str | Path,
    config: CollectConfig,
    progress: bool = True,
    engine: str = "local",
    address: str | None = None,
) -> dict:
    """Run (or resume) a collection into `out`.

    Args:
        out: dataset directory.
        config: `CollectConfig`.
        progress: show progress bars.
        engine: where the workers run, a key of `gpn_hil.compute.ENGINES` ("local", "ray").
        address: the Ray cluster to join (None: a Ray started here); ray only.

    Returns:
        The final manifest.

    Raises:
        DatasetError: `out` holds a collection made with other settings.
        EngineError: the engine cannot start, or lost its workers (finished shards are kept:
            rerun to resume).
    """
    spec = EngineSpec(engine, config.workers, address)
    with spec.open(start_emulator_worker) as workers:
        return collect_on(workers, out, config, progress)


def collect_on(
    engine: Engine, out: str | Path, config: CollectConfig, progress: bool = True
) -> dict:
    """`collect` on workers already started: an engine opened with `start_emulator_worker` as
    its setup (kept warm between collections, or wrapped, as the fault tests do)."""
    store = EpisodeStore(out)
    start = time.perf_counter()
    if store.exists():
        manifest = store.manifest()
        if manifest["config"] != json.loads(json.dumps(config.identity())):
            raise DatasetError(
                f"{out} holds a collection with other settings ({manifest['config']}); use "
                "another --out, or the same settings to resume it"
            )
        logger.info("resuming %s", out)
    else:
        elites, stats = _search(config, engine, progress)
        manifest = store.create(
            elites,
            {
                "created_by": " ".join(sys.argv),
                "seed": config.seed,
                "code_version": code_version(),
                "config": config.identity(),
                "archive": stats,
                "counts": {"elites": len(elites["policies"]), "episodes": 0},
                "timing_s": {"search": round(time.perf_counter() - start, 1)},
            },
        )
    policies = store.elites()["policies"]
    missing = store.missing_shards(config.shard_size)
    done = store.manifest()["counts"]["episodes"]
    execute_start = time.perf_counter()
    bar = tqdm(
        total=len(policies),
        initial=done,
        desc="executing",
        unit="throw",
        disable=not progress,
        mininterval=1.0,
    )
    for shard in missing:
        rows = np.arange(
            shard * config.shard_size, min((shard + 1) * config.shard_size, len(policies))
        )
        episodes = []
        for episode in engine.map(execute_episode, policies[rows], chunksize=4):
            episodes.append(episode)
            bar.update()
        store.write_shard(shard, _stack(rows, episodes))
    bar.close()
    manifest = store.manifest()
    timing = manifest.setdefault("timing_s", {})
    timing["execute"] = round(timing.get("execute", 0.0) + time.perf_counter() - execute_start, 1)
    store.write_manifest(manifest)
    return manifest


def export_repertoire(dataset: str | Path, path: str | Path) -> Path:
    """Write the compact repertoire that ships with the package: no trajectories.

    Fields: policies (N, 15), measures (N, 3), objective (N,), landing (N, 2) from the emulator;
    a JSON beside it records the manifest (command, seed, settings, counts, checksums).
    """
    store = EpisodeStore(dataset)
    episodes = store.load()
    manifest = store.manifest()
    path = Path(path)
    digest = save_npz(
        path,
        policies=episodes.policies,
        measures=episodes.measures.astype(np.float32),
        objective=episodes.objective.astype(np.float32),
        landing=episodes.landing,
    )
    record = {
        k: manifest[k]
        for k in ("created_by", "seed", "code_version", "config", "archive", "counts", "timing_s")
    }
    record["sha256"] = digest
    record["source_dataset"] = str(dataset)
    write_json(path.with_suffix(".json"), record, sort_keys=True)
    return path


def clean_throws(
    emulator: BaxterEmulator, policies: np.ndarray, count: int, seed: int = 0
) -> list[tuple[RetimedThrow, ThrowResult]]:
    """`count` of `policies`, in a seeded random order, that retime and, executed in `emulator`,
    touch nothing but the floor: [(RetimedThrow, ThrowResult), ...].

    Raises:
        ValueError: fewer than `count` such throws among the policies.
    """
    retimer = ThrowRetimer(emulator.model)
    chosen = []
    for index in np.random.default_rng(seed).permutation(len(policies)):
        throw = retimer.retime(policies[index])
        if not isinstance(throw, RetimedThrow):
            continue
        result = emulator.execute(throw.trajectory, throw.release_time)
        if result.landed_on == "floor" and len(result.contacts) == 1:
            chosen.append((throw, result))
            if len(chosen) == count:
                return chosen
    raise ValueError(f"only {len(chosen)} of {len(policies)} policies are clean throws")
