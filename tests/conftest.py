"""Shared fixtures: one Baxter model and one emulator per session (meshes take ~1 s to load)."""

from __future__ import annotations

import numpy as np
import pytest

from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from robot_emulator.world import BaxterEmulator


@pytest.fixture(scope="session")
def model() -> BaxterModel:
    return BaxterModel()


@pytest.fixture(scope="session")
def forward(model: BaxterModel) -> ForwardModel:
    return ForwardModel(model)


@pytest.fixture(scope="session")
def emulator(model: BaxterModel):
    with BaxterEmulator(model=model) as emulator:
        yield emulator


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
