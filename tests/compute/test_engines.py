"""Both engines keep the `Engine` contract, and a job gives the same bytes on either."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gpn_hil.compute import Engine, EngineError, EngineSpec
from gpn_hil.compute.conformance import CHECKS
from gpn_hil.hil.stack import free_port
from gpn_hil.learning.collect import CollectConfig, collect, collect_on, start_emulator_worker
from gpn_hil.learning.episodes import EpisodeStore
from gpn_hil.learning.qd_search import SearchConfig
from tests.compute.conftest import require_ray
from tests.processes import gone_within, killed_owner, reparented_within

ROOT = Path(__file__).resolve().parents[2]
# Small enough for the suite, big enough that both phases run many tasks on both workers.
TINY = CollectConfig(
    episodes=40,
    seed=3,
    shard_size=10,
    workers=1,
    search=SearchConfig(
        cells=(8, 8, 2, 2), emitters=2, gaussian_emitters=2, batch_size=16, iterations=10
    ),
)


# A job that owns a local engine of one worker, prints the worker's pid and waits to be killed.
# The worker's own pid: os.readlink("/proc/self") run there.
ENGINE_OWNER = """
import os, time
from gpn_hil.compute import EngineSpec
engine = EngineSpec("local", workers=1).open()
print(next(engine.map(os.readlink, ["/proc/self"])), flush=True)
time.sleep(600)
"""
# The same with a bare process pool, as the engine was before its workers watched their owner.
BARE_POOL_OWNER = """
import multiprocessing as mp, os, time
from concurrent.futures import ProcessPoolExecutor
pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))
print(pool.submit(os.readlink, "/proc/self").result(), flush=True)
time.sleep(600)
"""


def test_a_killed_job_leaves_no_local_worker_running() -> None:
    _, worker = killed_owner(ENGINE_OWNER)
    assert gone_within(worker, timeout_s=60), f"worker {worker} outlived its killed owner"


def test_a_bare_pool_worker_outlives_its_killed_owner() -> None:
    # Why the engine's workers watch their owner: without it one runs on, orphaned: adopted
    # by another process and still running.
    owner, worker = killed_owner(BARE_POOL_OWNER)
    try:
        assert reparented_within(worker, owner, timeout_s=60)
    finally:
        os.kill(worker, signal.SIGKILL)


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
def test_the_local_engine_keeps_the_contract(check) -> None:
    assert check(EngineSpec("local", workers=2))


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
def test_the_ray_engine_keeps_the_contract(check, ray_cluster: str) -> None:
    assert check(EngineSpec("ray", workers=2, address=ray_cluster))


def test_bad_engine_settings_are_refused_before_anything_starts() -> None:
    with pytest.raises(EngineError, match="unknown engine 'spark'"):
        EngineSpec("spark")
    with pytest.raises(EngineError, match="workers must be ≥ 1"):
        EngineSpec("local", workers=0)
    with pytest.raises(EngineError, match="for the ray engine"):
        EngineSpec("local", address="10.0.0.1:6379")
    with pytest.raises(EngineError, match="GPUs per worker are for the ray engine"):
        EngineSpec("local", gpus_per_worker=1)
    with pytest.raises(EngineError, match="GPUs per worker must be ≥ 0"):
        EngineSpec("ray", gpus_per_worker=-1)


def test_more_ray_workers_than_the_cluster_holds_are_refused(ray_cluster: str) -> None:
    with pytest.raises(EngineError, match="has 2 CPUs and 0 GPUs, fewer than the 3 workers"):
        EngineSpec("ray", workers=3, address=ray_cluster).open()
    with pytest.raises(EngineError, match=r"fewer than the 2 workers reserve \(2 CPUs, 1 GPUs"):
        EngineSpec("ray", workers=2, address=ray_cluster, gpus_per_worker=0.5).open()


class KillOneWorker(Engine):
    """A real Ray engine whose first worker process is SIGKILLed once, after `after` results
    of the episode-execution phase have come back (a fault drill, not a stand-in). Each actor
    holds two chunks of 4 episodes in flight, so with most of a shard still to come the killed
    one dies with tasks on it, which Ray must rerun on its replacement."""

    def __init__(self, engine: Any, after: int) -> None:
        super().__init__(engine.workers, None, ())
        self.engine, self.after = engine, after
        self.killed: int | None = None

    def map(
        self, function: Callable[[Any], Any], tasks: Iterable[Any], chunksize: int = 1
    ) -> Iterator[Any]:
        for count, result in enumerate(self.engine.map(function, tasks, chunksize), 1):
            executing = function.__name__ == "execute_episode"
            if self.killed is None and executing and count == self.after:
                self.killed = self.engine.worker_pids()[0]
                os.kill(self.killed, signal.SIGKILL)
            yield result

    def map_unordered(
        self, function: Callable[[Any], Any], tasks: Iterable[Any]
    ) -> Iterator[tuple[int, Any]]:
        return self.engine.map_unordered(function, tasks)

    def describe(self) -> str:
        return self.engine.describe()

    def close(self) -> None:
        self.engine.close()


def _dataset_arrays(path: Path) -> dict[str, np.ndarray]:
    arrays = {}
    for file in sorted(path.rglob("*.npz")):
        with np.load(file) as data:
            arrays.update({f"{file.relative_to(path)}:{k}": data[k] for k in data.files})
    return arrays


@pytest.mark.slow
def test_a_collection_is_bit_identical_on_ray_with_a_worker_killed(
    tmp_path: Path, ray_cluster: str
) -> None:
    local = collect(tmp_path / "local", TINY, progress=False)
    spec = EngineSpec("ray", workers=2, address=ray_cluster)
    drill = KillOneWorker(spec.open(start_emulator_worker), after=5)
    with drill:
        pids_before = set(drill.engine.worker_pids())
        on_ray = collect_on(drill, tmp_path / "ray", TINY, progress=False)
        pids_after = set(drill.engine.worker_pids())
    assert drill.killed in pids_before and drill.killed not in pids_after  # it was replaced
    assert len(pids_after) == 2
    # Every episode exactly once (load checks indices, uniqueness and checksums) ...
    episodes = EpisodeStore(tmp_path / "ray").load()
    assert len(episodes) == on_ray["counts"]["episodes"] == on_ray["counts"]["elites"]
    assert on_ray["counts"] == local["counts"] and on_ray["archive"] == local["archive"]
    # ... and the same bytes as one local worker made.
    expected, got = _dataset_arrays(tmp_path / "local"), _dataset_arrays(tmp_path / "ray")
    assert expected.keys() == got.keys() and len(expected) > 10
    for name, array in expected.items():
        np.testing.assert_array_equal(got[name], array, err_msg=name)


@pytest.mark.slow
def test_an_experiment_gives_the_same_results_on_ray(tmp_path: Path, ray_cluster: str) -> None:
    from gpn_hil.experiments.runner import run_experiments
    from gpn_hil.experiments.settings import ExperimentSettings

    results = {}
    # One local worker against two on Ray: neither the engine nor the count may show.
    for engine, address, workers in (("local", None, 1), ("ray", ray_cluster, 2)):
        out = tmp_path / engine
        settings = ExperimentSettings.quick(workers=workers)
        run_experiments(["3"], settings, out, "test", False, engine=engine, address=address)
        results[engine] = json.loads((out / "results.json").read_text())
    local, ray = results["local"], results["ray"]
    assert "on ray at" in ray["run"]["machine"] and "on ray" not in local["run"]["machine"]
    for result in (local, ray):  # timings differ; everything else must not
        for experiment in result["experiments"].values():
            experiment.pop("wall_s"), experiment.pop("stage_compute_s")
    assert ray["experiments"] == local["experiments"]
    assert ray["run"]["stages_from_cache"] == local["run"]["stages_from_cache"] == []
    caches = [_dataset_arrays(tmp_path / engine / "cache") for engine in ("local", "ray")]
    assert caches[0].keys() == caches[1].keys() and caches[0]
    for name, array in caches[0].items():
        if not name.endswith(":_compute_s"):  # how long the stage took
            np.testing.assert_array_equal(caches[1][name], array, err_msg=name)


@pytest.mark.slow
def test_a_training_sweep_gives_the_same_checkpoints_on_ray(
    tmp_path: Path, ray_cluster: str
) -> None:
    from gpn_hil import shipped
    from gpn_hil.files import sha256_of
    from gpn_hil.learning.training import TrainingRun, run_sweep, sweep_runs

    base = TrainingRun("gpn", {"epochs": 2}, str(shipped.REPERTOIRE), evaluate_every=2)
    digests = {}
    for engine, address in (("local", None), ("ray", ray_cluster)):
        runs = sweep_runs(base, {"seed": [0, 1]}, tmp_path / engine)
        with EngineSpec(engine, workers=2, address=address).open() as workers:
            # Trials come back as they end, in any order: each record by its checkpoint.
            records = {run.out: record for run, record in run_sweep(workers, runs)}
        digests[engine] = [sha256_of(run.out) for run in runs]
        assert [records[run.out]["checkpoint_sha256"] for run in runs] == digests[engine]
        assert [records[run.out]["seed"] for run in runs] == [0, 1]
    assert digests["ray"] == digests["local"]


def _start_head(port: int, env: dict[str, str]) -> None:
    subprocess.run(
        ["ray", "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false"],
        env=env,
        check=True,
        capture_output=True,
        timeout=120,
    )


def _ray_processes(port: int) -> dict[int, str]:
    """{pid: command line} of this machine's processes of the cluster whose GCS is on `port`
    (not `ray stop`: that would take the other tests' cluster down too)."""
    found = {}
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            text = cmdline.read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"gcs_server_port={port}" in text or f":{port} " in text:
            found[int(cmdline.parent.name)] = text
    return found


def _kill(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_a_lost_head_fails_the_collection_and_a_rerun_resumes(tmp_path: Path) -> None:
    """The head node killed mid-collection (its GCS, raylet and with it the workers, the only
    node of that cluster): the job ends with Ray's error, what was written stands, and the same
    command on a new head finishes the dataset, every episode once."""
    require_ray()
    ports = [free_port(), free_port()]
    # Ray's drivers wait 60 s for a lost GCS before giving up; 5 s is enough to tell here.
    env = {
        **os.environ,
        "RAY_gcs_rpc_server_reconnect_timeout_s": "5",
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    out = tmp_path / "repertoire"

    def command(port: int) -> list[str]:
        # The suite's small collection, through `collect` as the CLI calls it (Ray ends the
        # process that loses its head, so it runs in one of its own).
        code = (
            "from gpn_hil.learning.collect import collect; "
            "from tests.compute.test_engines import TINY; "
            f"collect({str(out)!r}, TINY, False, 'ray', '127.0.0.1:{port}')"
        )
        return [sys.executable, "-c", code]

    try:
        _start_head(ports[0], env)
        job = subprocess.Popen(
            command(ports[0]), env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        deadline = time.monotonic() + 600  # a hang guard, not a speed bound
        while not (out / "shards" / "episodes_00000.npz").exists():
            assert job.poll() is None, "the collection ended before its head could be lost"
            assert time.monotonic() < deadline, "no shard written in time"
            time.sleep(0.1)
        head = _ray_processes(ports[0])
        assert sum("gcs_server" in text for text in head.values()) == 1
        assert any("raylet" in text for text in head.values())
        _kill(list(head))
        _, stderr = job.communicate(timeout=300)
        assert job.returncode != 0
        assert "Failed to connect to GCS" in stderr.decode(), stderr.decode()[-2000:]
        partial = json.loads((out / "manifest.json").read_text())["counts"]
        assert 0 < partial["episodes"] < partial["elites"]
        _start_head(ports[1], env)
        resumed = subprocess.run(
            command(ports[1]), env=env, cwd=ROOT, capture_output=True, text=True, timeout=600
        )
        assert resumed.returncode == 0, resumed.stderr[-2000:]
    finally:
        for port in ports:
            _kill(list(_ray_processes(port)))
    assert len(EpisodeStore(out).load()) == partial["elites"]


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["collect", "--quick", "--address", "10.0.0.1:6379"], "for the ray engine"),
        (["experiment", "3", "--quick", "--engine", "spark"], "invalid choice: 'spark'"),
        (["train", "--engine", "ray", "--epochs", "1"], "are for --sweep"),
        (["train", "--sweep", "seed", "--epochs", "1"], "write it as NAME=V1,V2"),
        (
            ["train", "--sweep", "seed=0", "--engine", "ray", "--device", "cuda"],
            "add --gpus-per-worker",
        ),
        (["train", "--sweep", "seed=0", "--gpus-per-worker", "1"], "for the ray engine"),
    ],
)
def test_the_cli_refuses_bad_engine_options_before_any_work(
    tmp_path: Path, arguments: list[str], message: str
) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "gpn_hil.cli", *arguments, "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and message in result.stderr, result.stderr[-1000:]
    assert not (tmp_path / "out").exists()
