"""Shared fixtures: one Baxter model and one emulator per session (meshes take ~1 s to load)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from robot_emulator.world import BaxterEmulator

# One intra-op thread for torch in the test process: CI runs the suite on two cores that are
# busy with other work (and with the daemons the stack tests start), where threads only fight
# each other; one small training took 7.5 s with two threads and 1.5 s with one. The training
# tests compare runs with runs in the same process, so their results do not depend on it.
torch.set_num_threads(1)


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
