"""`gpn-hil collect`: QD search, emulator episodes, the dataset format, kill-and-resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gpn_hil.learning.episodes import DatasetError, EpisodeStore
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel

pytestmark = pytest.mark.slow

COLLECT = [sys.executable, "-m", "gpn_hil.cli", "collect", "--quick"]


def recorded_episodes(out: Path) -> int:
    """Episodes the collection's manifest records (0 before it has one)."""
    try:
        return int(json.loads((out / "manifest.json").read_text())["counts"]["episodes"])
    except (OSError, ValueError, KeyError):
        return 0


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A quick collection that was SIGKILLed after its first shard, then resumed."""
    out = tmp_path_factory.mktemp("collect") / "repertoire"
    first = subprocess.Popen(
        [*COLLECT, "--out", str(out)],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 900  # a hang guard, not a speed bound
    # Killed once the manifest records a shard: a shard's file is written before the manifest
    # says so, and a kill between the two left the manifest at 0 episodes on a loaded machine.
    while not recorded_episodes(out):
        assert first.poll() is None, "the collection ended before it could be interrupted"
        assert time.monotonic() < deadline, "no shard recorded in time"
        time.sleep(0.2)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    partial = json.loads((out / "manifest.json").read_text())
    assert 0 < partial["counts"]["episodes"] < partial["counts"]["elites"]
    resumed = subprocess.run(
        [*COLLECT, "--out", str(out)], capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    return out


def test_resumed_collection_has_every_episode_once(dataset: Path) -> None:
    store = EpisodeStore(dataset)
    manifest = store.manifest()
    episodes = store.load()  # verifies checksums, uniqueness and completeness
    assert len(episodes) == manifest["counts"]["elites"] == manifest["counts"]["episodes"] == 120
    assert not list(dataset.rglob("*.tmp"))
    for key in ("seed", "code_version", "config", "archive", "created_by"):
        assert key in manifest
    assert manifest["archive"]["qd_score"] > 0 and 0 < manifest["archive"]["coverage"] <= 1


def test_episodes_land_where_the_forward_model_says(dataset: Path) -> None:
    episodes = EpisodeStore(dataset).load()
    assert episodes.arm_positions.shape == (120, 64, 7)
    assert episodes.ball_positions.shape == (120, 32, 3)
    on_floor = episodes.landed_on == "floor"
    assert on_floor.mean() > 0.95
    predicted = ForwardModel(BaxterModel()).predict(episodes.policies).landing
    error = np.linalg.norm(episodes.landing[on_floor] - predicted[on_floor], axis=1)
    assert np.percentile(error, 95) < 0.02
    # measures are the forward model's landing point and lie inside the archive's ranges
    np.testing.assert_allclose(episodes.measures[:, :2], predicted, atol=1e-9)
    # the ball trajectory ends at the landing point
    np.testing.assert_allclose(
        episodes.ball_positions[on_floor, -1, :2], episodes.landing[on_floor], atol=1e-4
    )


def test_other_settings_are_refused_on_an_existing_dataset(dataset: Path) -> None:
    result = subprocess.run(
        [*COLLECT, "--out", str(dataset), "--seed", "5"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert "other settings" in result.stderr


def test_corrupt_shard_is_named(dataset: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    shard = copy / "shards" / "episodes_00001.npz"
    shard.write_bytes(shard.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(DatasetError, match=r"episodes_00001\.npz does not match its checksum"):
        EpisodeStore(copy).load()
    with pytest.raises(DatasetError, match="does not exist"):
        EpisodeStore(tmp_path / "nothing").load()


def test_figure1_from_the_dataset(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "fig1.png"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "gpn_hil.cli",
            "figure1",
            "--dataset",
            str(dataset),
            "--examples",
            "4",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
