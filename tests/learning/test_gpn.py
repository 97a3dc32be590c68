"""Generative policy models (the GPN and flow matching): real training on small data,
determinism, resumable checkpoints and sampling, each through the one shared interface."""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from gpn_hil import shipped as shipped_data
from gpn_hil.learning.generative import FAMILIES, load_sampler
from gpn_hil.learning.generative import family as registered_family
from gpn_hil.learning.generative.base import CheckpointError, PolicyModelTrainer
from gpn_hil.learning.generative.flow import FlowConfig, FlowTrainer
from gpn_hil.learning.generative.gpn import GPNConfig, GPNTrainer
from gpn_hil.throw.policy import validate_policies

SMALL_GPN = GPNConfig(
    noise_dim=16,
    hidden=(32, 32, 32),
    batch_size=50,
    epochs=4,
    generator_steps=5,
    checkpoint_every=2,
)
SMALL_FLOW = FlowConfig(hidden=(32, 32, 32), batch_size=50, epochs=4, sample_steps=4)
# Every registered family is tested here with a small network.
SMALL_CONFIGS = {"gpn": SMALL_GPN, "flow": SMALL_FLOW}


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    with np.load(shipped_data.REPERTOIRE) as shipped:
        return shipped["policies"][:600], shipped["landing"][:600]


@pytest.fixture(params=sorted(FAMILIES))
def family(request) -> tuple[type[PolicyModelTrainer], object, type]:
    entry = registered_family(request.param)
    return entry.trainer, SMALL_CONFIGS[entry.name], entry.sampler


def test_every_registered_family_has_a_small_test_config() -> None:
    assert set(SMALL_CONFIGS) == set(FAMILIES)
    for name, config in SMALL_CONFIGS.items():
        assert isinstance(config, registered_family(name).config)


def _weights(trainer: PolicyModelTrainer) -> list[torch.Tensor]:
    return [p.detach().clone() for net in trainer.networks.values() for p in net.parameters()]


def test_training_is_seeded_and_deterministic(data, model, family) -> None:
    trainer_type, config, _ = family
    runs = []
    for _ in range(2):
        trainer = trainer_type(*data, config, model)
        history = trainer.train(progress=False)
        runs.append((_weights(trainer), history))
    for a, b in zip(runs[0][0], runs[1][0], strict=True):
        assert torch.equal(a, b)
    assert runs[0][1] == runs[1][1] and len(runs[0][1]) == config.epochs
    losses = [v for record in runs[0][1] for k, v in record.items() if k != "epoch"]
    assert np.isfinite(losses).all()


def test_resumed_training_equals_uninterrupted(data, model, family, tmp_path: Path) -> None:
    trainer_type, config, _ = family
    straight = trainer_type(*data, config, model)
    straight.train(progress=False)
    first = trainer_type(*data, config, model)
    first.train(epochs=2, checkpoint=tmp_path / "model.pt", progress=False)
    second = trainer_type(*data, config, model)
    second.resume(tmp_path / "model.pt")
    assert second.epoch == 2
    second.train(progress=False)
    for a, b in zip(_weights(straight), _weights(second), strict=True):
        assert torch.equal(a, b)


@pytest.mark.slow
def test_gpn_learns_the_landing_reconstruction(data, model) -> None:
    config = GPNConfig(
        noise_dim=16, hidden=(64, 64, 64), batch_size=50, epochs=30, generator_steps=5
    )
    history = GPNTrainer(*data, config, model).train(progress=False)
    assert history[-1]["landing_error_m"] < 0.5 * history[0]["landing_error_m"]


@pytest.mark.slow
def test_flow_learns_the_velocity_field(data, model) -> None:
    config = FlowConfig(hidden=(64, 64, 64), batch_size=50, epochs=30)
    history = FlowTrainer(*data, config, model).train(progress=False)
    # Noise → data has variance 1 + var(data) per coordinate; a field that ignores its inputs
    # cannot go below var(x₁ − x₀) ≈ 1.3 × less than at the start. Learning must beat that.
    assert history[-1]["flow_loss"] < 0.7 * history[0]["flow_loss"]


def test_samples_are_inside_limits_and_flag_extrapolation(
    data, model, family, tmp_path: Path
) -> None:
    trainer_type, config, sampler_type = family
    trainer = trainer_type(*data, config, model)
    trainer.train(progress=False)
    sampler = load_sampler(trainer.save(tmp_path / "model.pt"))
    assert isinstance(sampler, sampler_type)
    inside, outside = data[1][0], np.array([8.0, 8.0])
    samples = sampler.sample(np.stack([inside, outside]), 200, seed=1)
    assert samples.policies.shape == (2, 200, 15) and samples.landing.shape == (2, 200, 2)
    validate_policies(samples.policies.reshape(-1, 15), model)
    assert samples.extrapolated.tolist() == [False, True]
    order = samples.ranked(np.stack([inside, outside]))
    errors = np.linalg.norm(samples.landing[0, order[0]] - inside, axis=1)
    assert (np.diff(errors) >= 0).all()
    again = sampler.sample(np.stack([inside, outside]), 200, seed=1)
    np.testing.assert_array_equal(again.policies, samples.policies)
    assert not np.array_equal(sampler.sample(inside, 200, seed=2).policies[0], again.policies[0])


def test_flow_landing_is_the_forward_models_prediction(data, model, forward, tmp_path) -> None:
    sampler = load_sampler(FlowTrainer(*data, SMALL_FLOW, model).save(tmp_path / "flow.pt"))
    samples = sampler.sample(data[1][:3], 20, seed=0)
    expected = forward.predict(samples.policies.reshape(-1, 15)).landing
    # Predicted on first use (a refining planner never asks), of the policies as drawn: a
    # caller that changes its policies in place first does not change their landing.
    samples.policies[..., 7:14] *= 0.5
    np.testing.assert_allclose(samples.landing.reshape(-1, 2), expected)
    assert samples.landing is samples.landing  # predicted once
    fresh = sampler.sample(data[1][:3], 20, seed=0)
    travelled = pickle.loads(pickle.dumps(fresh))  # to a worker, landing not yet made
    np.testing.assert_allclose(travelled.landing.reshape(-1, 2), expected)


def _landing_errors(samples, targets: np.ndarray, forward) -> np.ndarray:
    """(M, n) forward-model distance of each sample's landing from its target, m."""
    m, n = samples.policies.shape[:2]
    landing = forward.predict(samples.policies.reshape(-1, 15)).landing.reshape(m, n, 2)
    return np.linalg.norm(landing - targets[:, None], axis=-1)


def test_gpn_trained_through_the_projection_lands_on_its_conditions(
    data, model, forward, tmp_path
) -> None:
    config = dataclasses.replace(
        SMALL_GPN, projection=True, physics_weight=3.0, generator_steps=1, epochs=8
    )
    trainer = GPNTrainer(*data, config, model)
    history = trainer.train(progress=False, evaluate_every=2)
    evaluations = [h["eval_rmse_m"] for h in history if "eval_rmse_m" in h]
    # It learns to propose throws the projection can land (inside the velocity limits).
    assert evaluations[-1] < 0.6 * evaluations[0]
    path = trainer.save(tmp_path / "projected.pt")
    sampler = load_sampler(path)
    assert sampler.project and sampler.trained_with_projection
    targets = data[1][:6]
    samples = sampler.sample(targets, 16, seed=0)
    validate_policies(samples.policies.reshape(-1, 15), model)
    errors = _landing_errors(samples, targets, forward)
    # Expected landings are the forward model's, not the head's (which saw the raw proposal).
    np.testing.assert_allclose(
        samples.landing.reshape(-1, 2),
        forward.predict(samples.policies.reshape(-1, 15)).landing,
        atol=1e-12,
    )
    # The same noise without the projection: the proposals, none on target, each no nearer.
    proposals = _landing_errors(
        load_sampler(path, project=False).sample(targets, 16, seed=0), targets, forward
    )
    assert (errors <= proposals + 1e-9).all()
    assert np.mean(errors < 1e-6) > 0.2 and np.mean(proposals < 1e-6) == 0


def test_the_mode_seeking_term_spreads_the_flights(data, model) -> None:
    base = dataclasses.replace(SMALL_GPN, generator_steps=1, epochs=6)
    spread = {}
    for weight in (0.0, 2.0):
        config = dataclasses.replace(base, diversity_weight=weight)
        history = GPNTrainer(*data, config, model).train(progress=False, evaluate_every=6)
        spread[weight] = history[-1]["eval_diversity_m"]
        assert ("mode_seeking_ratio" in history[-1]) == (weight > 0)
    assert spread[2.0] > 1.1 * spread[0.0], spread


def test_the_feasibility_term_keeps_the_throws_clear(data, model, tmp_path: Path) -> None:
    from gpn_hil.planning.refine import CandidateRefiner

    refiner = CandidateRefiner(model)
    targets = data[1][:20]
    base = dataclasses.replace(
        SMALL_GPN, generator_steps=1, physics_weight=0.5, projection=True, epochs=6
    )
    shortfall = {}
    for weight in (0.0, 5.0):
        trainer = GPNTrainer(*data, dataclasses.replace(base, feasibility_weight=weight), model)
        history = trainer.train(progress=False)
        assert ("feasibility_shortfall" in history[-1]) == (weight > 0)
        sampler = load_sampler(trainer.save(tmp_path / f"feasibility{weight}.pt"))
        policies = sampler.sample(targets, 16, seed=0).policies.reshape(-1, 15)
        shortfall[weight] = refiner.feasibility_shortfall(policies)[0].mean()
    assert shortfall[5.0] < 0.5 * shortfall[0.0], shortfall


def test_projection_as_flow_sampling_guidance(data, model, forward) -> None:
    # The shipped flow model, trained without the projection: applied when sampling.
    assert not load_sampler(shipped_data.FLOW).project
    targets = data[1][:6]
    plain = load_sampler(shipped_data.FLOW).sample(targets, 16, seed=0)
    guided = load_sampler(shipped_data.FLOW, project=True).sample(targets, 16, seed=0)
    validate_policies(guided.policies.reshape(-1, 15), model)
    before, after = (_landing_errors(s, targets, forward) for s in (plain, guided))
    assert (after <= before + 1e-9).all()
    assert np.median(after) < 1e-6 < 0.01 < np.median(before)


def test_the_projection_lands_beside_the_pedestal_not_on_it(model, forward) -> None:
    """A ball touching down at the pedestal's back face would hit it: the projection aims
    such a target at its touchdown point (where the refiner aims), 6.6 cm behind; elsewhere
    at the target."""
    from gpn_hil.throw.touchdown import TouchdownPoints

    targets = np.array([[-0.50, -0.20], [1.2, -1.0]])
    aims = np.array([TouchdownPoints(model).aim(t) for t in targets])
    assert 0.06 < np.linalg.norm(aims[0] - targets[0]) < 0.07
    np.testing.assert_array_equal(aims[1], targets[1])
    samples = load_sampler(shipped_data.GPN_FEASIBLE).sample(targets, 16, seed=0)
    off_aim = _landing_errors(samples, aims, forward)
    assert np.median(off_aim, axis=1).max() < 1e-6, off_aim


def test_flow_integration_steps_can_be_set_when_loading(data, model) -> None:
    """Fewer midpoint steps give nearby samples from the same noise (8 against the
    checkpoint's 16); anything but a flow model, or no steps, is refused."""
    targets = data[1][:4]
    default = load_sampler(shipped_data.FLOW)
    fewer = load_sampler(shipped_data.FLOW, sample_steps=8)
    assert (default.sample_steps, fewer.sample_steps) == (16, 8)
    full = default.sample(targets, 32, seed=0).policies
    coarse = fewer.sample(targets, 32, seed=0).policies
    validate_policies(coarse.reshape(-1, 15), model)
    span = default.normalizer.policy_high - default.normalizer.policy_low
    change = np.abs(coarse - full) / span
    assert 0 < np.median(change) < 0.01, np.median(change)
    with pytest.raises(ValueError, match="at least 1"):
        load_sampler(shipped_data.FLOW, sample_steps=0)
    with pytest.raises(ValueError, match="holds a gpn model: sample_steps is for flow"):
        load_sampler(shipped_data.GPN, sample_steps=8)


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.zeros(3), np.zeros((2, 2, 2))])
def test_bad_conditions_are_refused(data, model, family, tmp_path: Path, bad) -> None:
    trainer_type, config, _ = family
    sampler = load_sampler(trainer_type(*data, config, model).save(tmp_path / "model.pt"))
    with pytest.raises(ValueError, match="conditions"):
        sampler.sample(bad, 4)


def test_bad_checkpoints_name_the_file_and_the_command(data, model, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"does not exist; make one with: gpn-hil train"):
        load_sampler(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"corrupt\.pt is not a readable GPN checkpoint"):
        load_sampler(corrupt)
    path = GPNTrainer(*data, SMALL_GPN, model).save(tmp_path / "small.pt")
    bigger = GPNConfig(noise_dim=16, hidden=(64, 64, 64), batch_size=50, epochs=4)
    with pytest.raises(CheckpointError, match="holds a network"):
        GPNTrainer(*data, bigger, model).resume(path)
    other = GPNTrainer(data[0][:300], data[1][:300], SMALL_GPN, model)
    with pytest.raises(CheckpointError, match="another dataset"):
        other.resume(path)
    with pytest.raises(CheckpointError, match="holds a gpn model, not flow"):
        FlowTrainer(*data, SMALL_FLOW, model).resume(path)


def test_checkpoint_from_another_model_definition_is_refused(data, model, tmp_path: Path) -> None:
    path = GPNTrainer(*data, SMALL_GPN, model).save(tmp_path / "gpn.pt")
    state = torch.load(path, weights_only=True)
    meta = json.loads(state["meta"])
    meta["model_signature"] = "0123456789abcdef"
    state["meta"] = json.dumps(meta)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="different model definition"):
        load_sampler(path)
    meta["model"] = "diffusion"
    state["meta"] = json.dumps(meta)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="unknown model family 'diffusion'"):
        load_sampler(path)


@pytest.mark.slow
@pytest.mark.parametrize("model_family", ["gpn", "flow"])
def test_train_command_resumes(tmp_path: Path, model_family: str) -> None:
    import subprocess
    import sys

    out = tmp_path / "model.pt"
    command = [
        sys.executable,
        "-m",
        "gpn_hil.cli",
        "train",
        "--model",
        model_family,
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
    assert load_sampler(out).meta["epoch"] == 2
    assert load_sampler(out).meta["model"] == model_family
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["epochs"] == 2 and record["seed"] == 0 and record["model"] == model_family
    assert record["created_by"].startswith("gpn-hil train --model")
    clash = subprocess.run(
        [*command, "--epochs", "3", "--seed", "7"], capture_output=True, text=True, timeout=300
    )
    assert clash.returncode == 2 and "other settings" in clash.stderr


def test_the_landing_area_says_where_it_is() -> None:
    """Two clusters of landings: a point between them is outside, and the refusal names the
    area's extent and the nearest point in it."""
    import numpy as np

    from gpn_hil.learning.generative.base import LandingArea

    rng = np.random.default_rng(0)
    landing = np.vstack(
        [
            rng.uniform([0.5, -1.0], [1.0, -0.5], (200, 2)),
            rng.uniform([2.0, 0.5], [2.5, 1.0], (200, 2)),
        ]
    )
    area = LandingArea.of(landing)
    gap = np.array([1.5, 0.0])
    assert area.outside(gap[None])[0] and not area.outside(np.array([[0.7, -0.7]]))[0]
    text = area.describe(gap)
    assert text.startswith("x 0.40…2.60 m, y -1.10…1.10 m"), text
    nearest = np.array([float(v) for v in text.split("(")[-1].rstrip(")").split(",")])
    assert not area.outside(nearest[None])[0]
    assert np.linalg.norm(nearest - gap) < 0.75


# Training devices (issue #15 item 7): the CPU by name is the default, bit for bit; CUDA where
# there is one, its checkpoints loading on the CPU.
DEVICE_CONFIGS = {
    **SMALL_CONFIGS,
    # Every differentiable physics module in the generator's loss, so each must be on the device.
    "gpn_physics": dataclasses.replace(
        SMALL_GPN,
        epochs=2,
        generator_steps=1,
        physics_weight=1.0,
        diversity_weight=1.0,
        range_weight=1.0,
        feasibility_weight=1.0,
        projection=True,
    ),
}


def _trainer_of(name: str) -> type[PolicyModelTrainer]:
    return registered_family(name.split("_")[0]).trainer


@pytest.mark.parametrize("name", sorted(DEVICE_CONFIGS))
def test_training_on_the_cpu_by_name_equals_the_default(
    data, model, tmp_path: Path, name: str
) -> None:
    trainer_type, config = _trainer_of(name), DEVICE_CONFIGS[name]
    default = trainer_type(*data, config, model)
    by_name = trainer_type(*data, config, model, device="cpu")
    assert default.device == by_name.device == torch.device("cpu")
    histories = [t.train(progress=False, evaluate_every=2) for t in (default, by_name)]
    assert histories[0] == histories[1]
    for a, b in zip(_weights(default), _weights(by_name), strict=True):
        assert torch.equal(a, b)
    state = torch.load(by_name.save(tmp_path / "model.pt"), weights_only=True)
    assert json.loads(state["meta"])["device"] == "cpu"


def test_auto_is_the_cpu_without_cuda_and_cuda_is_refused(monkeypatch) -> None:
    from gpn_hil.learning.generative.base import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match=r"device 'cuda': torch .*; use --device cpu"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match="not supported"):
        resolve_device("meta")


def test_train_command_refuses_cuda_without_a_gpu(monkeypatch, capsys, tmp_path: Path) -> None:
    from gpn_hil.cli.main import main

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    out = tmp_path / "model.pt"
    assert main(["train", "--device", "cuda", "--epochs", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error: device 'cuda': torch" in err and "--device cpu" in err, err
    assert "Traceback" not in err and not out.exists()


def test_a_checkpoint_resumes_only_on_the_kind_of_device_it_was_trained_on(
    data, model, tmp_path: Path
) -> None:
    path = GPNTrainer(*data, SMALL_GPN, model).save(tmp_path / "gpn.pt")
    state = torch.load(path, weights_only=True)
    meta = json.loads(state["meta"])
    meta["device"] = "cuda"
    state["meta"] = json.dumps(meta)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match=r"trained on cuda.*--device cuda"):
        GPNTrainer(*data, SMALL_GPN, model).resume(path)
    del meta["device"]  # a checkpoint from before the choice: the CPU
    state["meta"] = json.dumps(meta)
    torch.save(state, path)
    GPNTrainer(*data, SMALL_GPN, model).resume(path)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
@pytest.mark.parametrize("name", sorted(DEVICE_CONFIGS))
def test_training_on_cuda_gives_a_checkpoint_that_samples_on_the_cpu(
    data, model, tmp_path: Path, name: str
) -> None:
    trainer_type, config = _trainer_of(name), DEVICE_CONFIGS[name]
    trainer = trainer_type(*data, config, model, device="cuda")
    assert trainer.rng.device.type == "cuda" and trainer.conditions.device.type == "cuda"
    history = trainer.train(progress=False, evaluate_every=2)
    assert all(p.device.type == "cuda" for p in _weights(trainer))
    assert np.isfinite([v for r in history for v in r.values()]).all()
    again = trainer_type(*data, config, model, device="cuda")
    assert again.train(progress=False, evaluate_every=2) == history  # deterministic on the GPU
    path = trainer.save(tmp_path / "model.pt")
    state = torch.load(path, weights_only=True)  # no map_location: every tensor is a CPU one

    def tensors(value):
        if isinstance(value, torch.Tensor):
            yield value
        elif isinstance(value, dict):
            for item in value.values():
                yield from tensors(item)
        elif isinstance(value, list | tuple):
            for item in value:
                yield from tensors(item)

    assert all(t.device.type == "cpu" for t in tensors(state))
    assert json.loads(state["meta"])["device"] == "cuda"
    sampler = load_sampler(path)
    samples = sampler.sample(data[1][:3], 8, seed=0)
    validate_policies(samples.policies.reshape(-1, 15), model)
    # Resumed on the GPU it continues as if uninterrupted; on the CPU it is refused.
    first = trainer_type(*data, config, model, device="cuda")
    first.train(epochs=1, checkpoint=tmp_path / "half.pt", progress=False)
    second = trainer_type(*data, config, model, device="cuda")
    second.resume(tmp_path / "half.pt")
    second.train(progress=False)
    straight = trainer_type(*data, config, model, device="cuda")
    straight.train(progress=False)
    for a, b in zip(_weights(straight), _weights(second), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(CheckpointError, match="trained on cuda"):
        trainer_type(*data, config, model).resume(tmp_path / "half.pt")
