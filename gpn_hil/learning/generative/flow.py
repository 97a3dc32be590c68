"""Conditional flow matching over throws: a second generator family for p(π | c).

Beyond the paper (issue #5 item 6). A velocity field v(x, t, c) is trained to carry Gaussian noise
x₀ to repertoire policies x₁ (normalised to [−1, 1]) along straight lines, conditioned on the
landing point c (rectified flow / conditional flow matching, Lipman et al. 2023; Liu et al.
2023): with x_t = (1 − t) x₀ + t x₁ the loss is ‖v(x_t, t, c) − (x₁ − x₀)‖². Sampling integrates
dx/dt = v from t = 0 to 1 with the midpoint rule; the result is clipped to the limits. There is
no landing head, so the expected landing of a sample is the forward model's prediction.

Unlike the GAN there is no adversarial game to balance, so the model covers the repertoire's
modes rather than collapsing onto a few (measured in benchmarks/gpn_quality.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from gpn_hil.learning.generative.base import (
    ModelFamily,
    PolicyModelTrainer,
    PolicySampler,
    mlp,
    network_signature,
)


@dataclass(frozen=True)
class FlowConfig:
    """Architecture, training schedule and integrator.

    Attributes:
        hidden: widths of the velocity field's hidden layers.
        time_features: sinusoidal features of t fed to the network (even).
        learning_rate: Adam step size. batch_size: samples per update. epochs: passes over the data.
        sample_steps: midpoint steps from noise to policy (two network evaluations each).
        seed: seeds initialisation, noise and shuffling. checkpoint_every: epochs between them.
    """

    hidden: tuple[int, ...] = (256, 256, 256)
    time_features: int = 16
    learning_rate: float = 1e-3
    batch_size: int = 250
    epochs: int = 1000
    sample_steps: int = 16
    seed: int = 0
    checkpoint_every: int = 50

    def architecture(self) -> dict:
        """The settings that define the network's shape."""
        return {"hidden": list(self.hidden), "time_features": self.time_features}

    def signature(self) -> str:
        """Identifies the network definition: parameter names and shapes of every network."""
        return network_signature({"V": VelocityField(self)})

    @classmethod
    def from_dict(cls, data: dict) -> FlowConfig:
        """The config from its checkpointed form (JSON lists back to tuples)."""
        return cls(**{**data, "hidden": tuple(data["hidden"])})


class VelocityField(nn.Module):
    """v(x, t, c): (K, 15) unit policies, (K,) times in [0, 1], (K, 2) unit landings → (K, 15)."""

    frequencies: torch.Tensor  # a buffer (register_buffer)

    def __init__(self, config: FlowConfig) -> None:
        super().__init__()
        half = config.time_features // 2
        self.register_buffer(
            "frequencies", torch.exp(torch.linspace(0.0, math.log(100.0), half)), persistent=False
        )
        self.net = mlp([15 + 2 + 2 * half, *config.hidden, 15], False, nn.SiLU)

    def forward(self, x: torch.Tensor, t: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        angles = t[:, None] * self.frequencies[None]
        return self.net(torch.cat([x, c, torch.sin(angles), torch.cos(angles)], dim=1))


def integrate(
    field: VelocityField,
    unit_conditions: torch.Tensor,
    steps: int,
    generator: torch.Generator | None,
) -> torch.Tensor:
    """Noise to (K, 15) unit policies for (K, 2) unit conditions: `steps` midpoint steps of the
    velocity field from t = 0 to 1 (two evaluations each), clamped to [−1, 1]."""
    device = unit_conditions.device
    x = torch.randn(len(unit_conditions), 15, generator=generator, device=device)
    dt = 1.0 / steps
    for k in range(steps):
        t = torch.full((len(x),), k * dt, device=device)
        half = x + 0.5 * dt * field(x, t, unit_conditions)
        x = x + dt * field(half, t + 0.5 * dt, unit_conditions)
    return x.clamp(-1.0, 1.0)


class FlowTrainer(PolicyModelTrainer):
    """Trains the velocity field; see `PolicyModelTrainer` for arguments and checkpoints.

    Epoch records: 'flow_loss' (mean squared velocity error, unit policy space).
    """

    family = "flow"

    def _build(self) -> tuple[dict[str, nn.Module], dict[str, torch.optim.Optimizer]]:
        # Initialised on the CPU (as ever), then moved: the same weights on every device.
        self.field = VelocityField(self.config).to(self.device)
        self.optimizer = torch.optim.Adam(self.field.parameters(), lr=self.config.learning_rate)
        return {"field": self.field}, {"optimizer": self.optimizer}

    def _train_epoch(self, order: torch.Tensor) -> dict[str, float]:
        losses = []
        for index in self.batches(order):
            target, c = self.policies[index], self.conditions[index]
            noise = torch.randn(target.shape, generator=self.rng, device=self.device)
            t = torch.rand(len(index), generator=self.rng, device=self.device)
            x = (1 - t[:, None]) * noise + t[:, None] * target
            loss = ((self.field(x, t, c) - (target - noise)) ** 2).mean()
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            losses.append(loss.item())
            self.updates += 1
        return {"flow_loss": float(np.mean(losses))}

    def sample_unit(
        self, unit_conditions: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        self.field.eval()
        try:
            with torch.no_grad():
                return integrate(self.field, unit_conditions, self.config.sample_steps, generator)
        finally:
            self.field.train()


class FlowSampler(PolicySampler):
    """Integrates the trained velocity field; expected landings come from the forward model.

    Args:
        sample_steps: midpoint steps per sample; None: the checkpoint's `sample_steps`.

    Raises:
        ValueError: `sample_steps` below 1.
    """

    config_type = FlowConfig

    def __init__(
        self, state: dict, meta: dict, project: bool | None = None, sample_steps: int | None = None
    ) -> None:
        super().__init__(state, meta, project)
        if sample_steps is not None and sample_steps < 1:
            raise ValueError(f"sample_steps must be at least 1, not {sample_steps}")
        self.sample_steps = self.config.sample_steps if sample_steps is None else sample_steps
        self.field = VelocityField(self.config)
        self.field.load_state_dict(state["field"])
        self.field.eval()

    def _draw(
        self, unit_conditions: torch.Tensor, rng: torch.Generator | None
    ) -> tuple[np.ndarray, None]:
        unit = integrate(self.field, unit_conditions, self.sample_steps, rng)
        return unit.numpy(), None


FAMILY = ModelFamily("flow", FlowConfig, FlowTrainer, FlowSampler)
