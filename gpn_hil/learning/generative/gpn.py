"""The Generative Policy Network: a conditional GAN over throws, p(π | c) (paper III.B–C).

G(z, c) maps noise z ∈ R^100 and a landing point c to a 15-D policy and the landing point it
expects; D(π, c) tells repertoire policies from generated ones. Loss (Eq. 2): the GAN game plus
‖G(z, c)_T − c‖ on the generator's landing output, in metres.

Policies are normalised to [−1, 1] by Baxter's limits and the generator ends in tanh, so every
generated policy is inside the limits. Conditions are normalised by the training landing area.
The default network is the paper's DCGAN-style one: four fully connected ReLU layers (batch norm
in the generator, as DCGAN), trained with Adam (lr 2e-4, β1 0.5), batch 250, 1000 epochs and 20
generator updates per discriminator update.
"""

from __future__ import annotations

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
class GPNConfig:
    """Architecture and training schedule (defaults: the paper's settings).

    Attributes:
        noise_dim: size of z.
        hidden: widths of the hidden layers (three, so four layers with the output).
        learning_rate: Adam step size for both networks. beta1: Adam β1 (DCGAN's 0.5).
        batch_size: samples per update.
        epochs: passes of the generator over the training set.
        generator_steps: generator updates per discriminator update (paper 20).
        landing_weight: weight of Eq. 2's ‖G(z, c)_T − c‖ term.
        seed: seeds initialisation, noise and shuffling.
        checkpoint_every: epochs between checkpoints.
    """

    noise_dim: int = 100
    hidden: tuple[int, ...] = (256, 256, 256)
    learning_rate: float = 2e-4
    beta1: float = 0.5
    batch_size: int = 250
    epochs: int = 1000
    generator_steps: int = 20
    landing_weight: float = 1.0
    seed: int = 0
    checkpoint_every: int = 50

    def architecture(self) -> dict:
        """The settings that define the networks' shapes."""
        return {"noise_dim": self.noise_dim, "hidden": list(self.hidden)}

    def signature(self) -> str:
        """Identifies the network definition: parameter names and shapes of every network."""
        return network_signature({"G": Generator(self), "D": Discriminator(self)})

    @classmethod
    def from_dict(cls, data: dict) -> GPNConfig:
        """The config from its checkpointed form (JSON lists back to tuples)."""
        return cls(**{**data, "hidden": tuple(data["hidden"])})


class Generator(nn.Module):
    """G(z, c) → (policy in [−1, 1]^15, expected landing in normalised coordinates)."""

    def __init__(self, config: GPNConfig) -> None:
        super().__init__()
        self.net = mlp([config.noise_dim + 2, *config.hidden, 17], True, nn.ReLU)

    def forward(self, z: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(torch.cat([z, c], dim=1))
        return torch.tanh(out[:, :15]), out[:, 15:]


class Discriminator(nn.Module):
    """D(π, c) → logit that (π, c) comes from the repertoire."""

    def __init__(self, config: GPNConfig) -> None:
        super().__init__()
        self.net = mlp([15 + 2, *config.hidden, 1], False, lambda: nn.LeakyReLU(0.2))

    def forward(self, policy: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([policy, c], dim=1))[:, 0]


class GPNTrainer(PolicyModelTrainer):
    """Trains the GPN with Eq. 2; see `PolicyModelTrainer` for arguments and checkpoints.

    Epoch records: 'g_adversarial', 'landing_error_m' (Eq. 2's term), 'd_loss'.
    """

    family = "gpn"

    def _build(self) -> tuple[dict[str, nn.Module], dict[str, torch.optim.Optimizer]]:
        config = self.config
        self.generator, self.discriminator = Generator(config), Discriminator(config)
        betas = (config.beta1, 0.999)
        self.g_opt = torch.optim.Adam(
            self.generator.parameters(), lr=config.learning_rate, betas=betas
        )
        self.d_opt = torch.optim.Adam(
            self.discriminator.parameters(), lr=config.learning_rate, betas=betas
        )
        self._scale = torch.tensor(
            (self.normalizer.landing_high - self.normalizer.landing_low) / 2, dtype=torch.float32
        )
        networks = {"generator": self.generator, "discriminator": self.discriminator}
        return networks, {"g_opt": self.g_opt, "d_opt": self.d_opt}

    def _generator_step(self, index: torch.Tensor) -> tuple[float, float]:
        c = self.conditions[index]
        z = torch.randn(len(index), self.config.noise_dim, generator=self.rng)
        fake, landing = self.generator(z, c)
        adversarial = nn.functional.binary_cross_entropy_with_logits(
            self.discriminator(fake, c), torch.ones(len(index))
        )
        # Eq. 2's reconstruction term, in metres: normalised error × half the area's size.
        landing_error = torch.linalg.norm((landing - c) * self._scale, dim=1).mean()
        loss = adversarial + self.config.landing_weight * landing_error
        self.g_opt.zero_grad()
        loss.backward()
        self.g_opt.step()
        return adversarial.item(), landing_error.item()

    def _discriminator_step(self, index: torch.Tensor) -> float:
        c, real = self.conditions[index], self.policies[index]
        z = torch.randn(len(index), self.config.noise_dim, generator=self.rng)
        with torch.no_grad():
            fake, _ = self.generator(z, c)
        logits = self.discriminator(torch.cat([real, fake]), torch.cat([c, c]))
        targets = torch.cat([torch.ones(len(index)), torch.zeros(len(index))])
        loss = nn.functional.binary_cross_entropy_with_logits(logits, targets)
        self.d_opt.zero_grad()
        loss.backward()
        self.d_opt.step()
        return loss.item()

    def _train_epoch(self, order: torch.Tensor) -> dict[str, float]:
        g_losses, landing_errors, d_losses = [], [], []
        for index in self.batches(order):
            if self.updates % self.config.generator_steps == 0:
                d_losses.append(self._discriminator_step(index))
            adversarial, landing_error = self._generator_step(index)
            g_losses.append(adversarial)
            landing_errors.append(landing_error)
            self.updates += 1
        return {
            "g_adversarial": float(np.mean(g_losses)),
            "landing_error_m": float(np.mean(landing_errors)),
            "d_loss": float(np.mean(d_losses)) if d_losses else float("nan"),
        }


class GPNSampler(PolicySampler):
    """Samples G(z, c); the expected landing is the generator's own landing output."""

    config_type = GPNConfig

    def __init__(self, state: dict, meta: dict) -> None:
        super().__init__(state, meta)
        self.generator = Generator(self.config)
        self.generator.load_state_dict(state["generator"])
        self.generator.eval()

    def _draw(
        self, unit_conditions: torch.Tensor, rng: torch.Generator | None
    ) -> tuple[np.ndarray, np.ndarray]:
        z = torch.randn(len(unit_conditions), self.config.noise_dim, generator=rng)
        unit_policy, unit_landing = self.generator(z, unit_conditions)
        return unit_policy.numpy(), unit_landing.numpy()


FAMILY = ModelFamily("gpn", GPNConfig, GPNTrainer, GPNSampler)
