"""The GPN core: training on small real data, determinism, resumable checkpoints, sampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gpn_hil.cli import SHIPPED_REPERTOIRE
from gpn_hil.gpn import CheckpointError, GPNConfig, GPNSampler, GPNTrainer
from gpn_hil.policy import validate_policies

SMALL = GPNConfig(
    noise_dim=16,
    hidden=(32, 32, 32),
    batch_size=50,
    epochs=4,
    generator_steps=5,
    checkpoint_every=2,
)


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    with np.load(SHIPPED_REPERTOIRE) as shipped:
        return shipped["policies"][:600], shipped["landing"][:600]


def _weights(trainer: GPNTrainer) -> list[torch.Tensor]:
    return [p.detach().clone() for p in trainer.generator.parameters()]


def test_training_is_seeded_and_deterministic(data, model) -> None:
    runs = []
    for _ in range(2):
        trainer = GPNTrainer(*data, SMALL, model)
        history = trainer.train(progress=False)
        runs.append((_weights(trainer), history))
    for a, b in zip(runs[0][0], runs[1][0], strict=True):
        assert torch.equal(a, b)
    assert runs[0][1] == runs[1][1]
    assert all(np.isfinite([h["g_adversarial"], h["d_loss"]]).all() for h in runs[0][1])


def test_resumed_training_equals_uninterrupted(data, model, tmp_path: Path) -> None:
    straight = GPNTrainer(*data, SMALL, model)
    straight.train(progress=False)
    first = GPNTrainer(*data, SMALL, model)
    first.train(epochs=2, checkpoint=tmp_path / "gpn.pt", progress=False)
    second = GPNTrainer(*data, SMALL, model)
    second.resume(tmp_path / "gpn.pt")
    assert second.epoch == 2
    second.train(progress=False)
    for a, b in zip(_weights(straight), _weights(second), strict=True):
        assert torch.equal(a, b)


def test_landing_reconstruction_is_learned(data, model) -> None:
    config = GPNConfig(
        noise_dim=16, hidden=(64, 64, 64), batch_size=50, epochs=30, generator_steps=5
    )
    history = GPNTrainer(*data, config, model).train(progress=False)
    assert history[-1]["landing_error_m"] < 0.5 * history[0]["landing_error_m"]


def test_samples_are_inside_limits_and_flag_extrapolation(data, model, tmp_path: Path) -> None:
    trainer = GPNTrainer(*data, SMALL, model)
    trainer.train(progress=False)
    sampler = GPNSampler(trainer.save(tmp_path / "gpn.pt"))
    inside, outside = data[1][0], np.array([8.0, 8.0])
    samples = sampler.sample(np.stack([inside, outside]), 200, seed=1)
    assert samples.policies.shape == (2, 200, 15) and samples.landing.shape == (2, 200, 2)
    validate_policies(samples.policies.reshape(-1, 15), model)
    assert samples.extrapolated.tolist() == [False, True]
    order = samples.ranked(np.stack([inside, outside]))
    errors = np.linalg.norm(samples.landing[0, order[0]] - inside, axis=1)
    assert (np.diff(errors) >= 0).all()
    again = sampler.sample(inside, 200, seed=1)
    np.testing.assert_array_equal(again.policies[0], samples.policies[0])


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.zeros(3), np.zeros((2, 2, 2))])
def test_bad_conditions_are_refused(data, model, tmp_path: Path, bad) -> None:
    trainer = GPNTrainer(*data, SMALL, model)
    sampler = GPNSampler(trainer.save(tmp_path / "gpn.pt"))
    with pytest.raises(ValueError, match="conditions"):
        sampler.sample(bad, 4)


def test_bad_checkpoints_name_the_file_and_the_command(data, model, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"does not exist; make one with: gpn-hil train"):
        GPNSampler(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"corrupt\.pt is not a readable GPN checkpoint"):
        GPNSampler(corrupt)
    path = GPNTrainer(*data, SMALL, model).save(tmp_path / "small.pt")
    bigger = GPNConfig(noise_dim=16, hidden=(64, 64, 64), batch_size=50, epochs=4)
    with pytest.raises(CheckpointError, match="holds a network"):
        GPNTrainer(*data, bigger, model).resume(path)
    other = GPNTrainer(data[0][:300], data[1][:300], SMALL, model)
    with pytest.raises(CheckpointError, match="another dataset"):
        other.resume(path)


def test_checkpoint_from_another_model_definition_is_refused(data, model, tmp_path: Path) -> None:
    import json

    path = GPNTrainer(*data, SMALL, model).save(tmp_path / "gpn.pt")
    state = torch.load(path, weights_only=True)
    meta = json.loads(state["meta"])
    meta["model_signature"] = "0123456789abcdef"
    state["meta"] = json.dumps(meta)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="different model definition"):
        GPNSampler(path)


def test_train_command_resumes(tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    out = tmp_path / "gpn.pt"
    command = [
        sys.executable,
        "-m",
        "gpn_hil.cli",
        "train",
        "--out",
        str(out),
        "--batch-size",
        "500",
    ]
    first = subprocess.run([*command, "--epochs", "1"], capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    second = subprocess.run(
        [*command, "--epochs", "2"], capture_output=True, text=True, timeout=300
    )
    assert second.returncode == 0, second.stderr
    assert "resuming" in second.stdout and "at epoch 1" in second.stdout
    assert GPNSampler(out).meta["epoch"] == 2
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["epochs"] == 2 and record["seed"] == 0
    assert record["created_by"].startswith("gpn-hil train --out")
    clash = subprocess.run(
        [*command, "--epochs", "3", "--seed", "7"], capture_output=True, text=True, timeout=300
    )
    assert clash.returncode == 2 and "other settings" in clash.stderr
