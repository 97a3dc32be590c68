"""The repertoire shipped in gpn_hil/data, made by `gpn-hil collect` (its record says how)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpn_hil import shipped as shipped_data
from gpn_hil.motion.retiming import ThrowRetimer


@pytest.fixture(scope="module")
def shipped() -> dict[str, np.ndarray]:
    with np.load(shipped_data.REPERTOIRE) as data:
        return {key: data[key] for key in data.files}


def test_record_names_command_seed_and_checksum(shipped) -> None:
    from gpn_hil.files import sha256_of

    record = json.loads(shipped_data.REPERTOIRE.with_suffix(".json").read_text())
    assert (
        "gpn-hil collect" in record["created_by"] or "gpn_hil.cli collect" in record["created_by"]
    )
    assert record["seed"] == 0
    assert record["sha256"] == sha256_of(shipped_data.REPERTOIRE)
    assert record["counts"]["episodes"] == len(shipped["policies"]) >= 15_000


def test_shipped_policies_are_valid_and_diverse(shipped, model) -> None:
    from gpn_hil.throw.policy import validate_policies

    validate_policies(shipped["policies"], model)
    assert shipped["measures"].shape == (len(shipped["policies"]), 4)
    # many different throws per landing area: distinct apex/heading cells within 25 cm squares
    cells = np.floor(shipped["landing"] / 0.25).astype(int)
    _, per_cell = np.unique(cells, axis=0, return_counts=True)
    assert np.median(per_cell) >= 5


def test_random_shipped_episodes_land_where_recorded(shipped, emulator, model) -> None:
    retimer = ThrowRetimer(model)
    rng = np.random.default_rng()  # a different sample every run
    for index in rng.choice(len(shipped["policies"]), size=6, replace=False):
        throw = retimer.retime(shipped["policies"][index])
        result = emulator.execute(throw.trajectory, throw.release_time)
        assert result.landing_point is not None, f"episode {index} did not land"
        error = np.linalg.norm(result.landing_point - shipped["landing"][index])
        assert error < 0.02, f"episode {index} landed {error * 100:.1f} cm from its record"


def test_shipped_gpn_was_trained_on_the_shipped_repertoire(shipped, model) -> None:
    from gpn_hil.files import sha256_of
    from gpn_hil.learning.generative import load_sampler
    from gpn_hil.learning.generative.base import dataset_checksum
    from gpn_hil.learning.generative.gpn import GPNSampler
    from gpn_hil.throw.policy import validate_policies

    path = shipped_data.GPN
    record = json.loads(path.with_suffix(".json").read_text())
    assert record["created_by"].startswith("gpn-hil train") and record["seed"] == 0
    assert record["checkpoint_sha256"] == sha256_of(path)
    assert record["config"]["generator_steps"] == 20 and record["epochs"] == 1000
    landed = np.isfinite(shipped["landing"]).all(axis=1)
    expected = dataset_checksum(shipped["policies"][landed], shipped["landing"][landed])
    sampler = load_sampler(path)
    assert isinstance(sampler, GPNSampler)
    assert sampler.meta["dataset_sha256"] == record["dataset_sha256"] == expected
    samples = sampler.sample(shipped["landing"][:5], 50, seed=0)
    validate_policies(samples.policies.reshape(-1, 15), model)
    assert not samples.extrapolated.any()


def test_shipped_flow_model_was_trained_on_the_shipped_repertoire(shipped, model) -> None:
    from gpn_hil.files import sha256_of
    from gpn_hil.learning.generative import load_sampler
    from gpn_hil.learning.generative.base import dataset_checksum
    from gpn_hil.learning.generative.flow import FlowSampler

    path = shipped_data.FLOW
    record = json.loads(path.with_suffix(".json").read_text())
    assert record["created_by"].startswith("gpn-hil train --model flow") and record["seed"] == 0
    assert record["checkpoint_sha256"] == sha256_of(path) and record["epochs"] == 1000
    landed = np.isfinite(shipped["landing"]).all(axis=1)
    expected = dataset_checksum(shipped["policies"][landed], shipped["landing"][landed])
    sampler = load_sampler(path)
    assert isinstance(sampler, FlowSampler)
    assert sampler.meta["dataset_sha256"] == record["dataset_sha256"] == expected
    targets = shipped["landing"][:5]
    samples = sampler.sample(targets, 64, seed=0)
    # Trained, not random: the best of 64 by the forward model is near each target.
    best = np.take_along_axis(samples.landing, samples.ranked(targets)[:, :1, None], axis=1)
    assert np.linalg.norm(best[:, 0] - targets, axis=1).max() < 0.15


def test_shipped_physics_gpn_lands_its_policies_near_the_condition(shipped, forward) -> None:
    from gpn_hil.files import sha256_of
    from gpn_hil.learning.generative import load_sampler

    path = shipped_data.GPN_PHYSICS
    record = json.loads(path.with_suffix(".json").read_text())
    assert "gpn-hil train --model gpn --physics-weight 3" in record["created_by"]
    assert record["seed"] == 0 and record["checkpoint_sha256"] == sha256_of(path)
    sampler = load_sampler(path)
    assert sampler.config.physics_weight == 3.0 and sampler.config.generator_steps == 1
    landings = shipped["landing"][np.isfinite(shipped["landing"]).all(axis=1)]
    targets = landings[:: len(landings) // 20][:20]
    samples = sampler.sample(targets, 10, seed=0)
    landed = forward.predict(samples.policies.reshape(-1, 15)).landing.reshape(20, 10, 2)
    # The policies themselves (not a head) land near c: median error well under the paper
    # schedule's 0.5 m.
    assert np.median(np.linalg.norm(landed - targets[:, None], axis=-1)) < 0.25
