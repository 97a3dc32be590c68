"""The Generative Policy Network: a conditional GAN over throws, p(π | c) (paper III.B–C).

G(z, c) maps noise z ∈ R^100 and a landing point c to a 15-D policy and the landing point it
expects; D(π, c) tells repertoire policies from generated ones. Loss (Eq. 2): the GAN game plus
‖G(z, c)_T − c‖ on the generator's landing output, in metres.

Beyond the paper (issue #15), each switchable in `GPNConfig`: the landing term on the policy's
own landing through the differentiable forward model (`physics_weight`), a 1:1 update ratio,
hinge loss and spectral norm in D, a mode-seeking term against collapse (`diversity_weight`), a
joint-range term that keeps throws retimable (`range_weight`), a feasibility term on the
refiner's range and body-clearance proxies with their analytic gradients (`feasibility_weight`),
and the landing projection as the generator's last layer (`projection`): the generator
proposes a throw, `gpn_hil.throw.landing_projection` moves its release velocities to the nearest
that land on c, and D judges the projected throw, so the game shapes only the spread of styles.

Policies are normalised to [−1, 1] by Baxter's limits and the generator ends in tanh, so every
generated policy is inside the limits. Conditions are normalised by the training landing area.
The default network is the paper's DCGAN-style one: four fully connected ReLU layers (batch norm
in the generator, as DCGAN), trained with Adam (lr 2e-4, β1 0.5), batch 250, 1000 epochs and 20
generator updates per discriminator update.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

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

if TYPE_CHECKING:
    from gpn_hil.planning.refine import CandidateRefiner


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
        landing_weight: weight of Eq. 2's ‖G(z, c)_T − c‖ term (the generator's own head).
        physics_weight: weight of ‖f(G(z, c)) − c‖, m, where f is the differentiable forward
            model (`gpn_hil.throw.torch_model`): the *policy's* landing, not the head's. 0 is
            the paper's Eq. 2.
        adversarial_loss: "bce" (the paper's, DCGAN) or "hinge" (with the hinge loss the
            discriminator keeps a useful gradient when it wins).
        spectral_norm: spectral normalisation of the discriminator's layers.
        diversity_weight: weight of a mode-seeking term (after Mao et al. 2019, "Mode Seeking
            GANs"; beyond the paper): two noises for one condition should give flights as far
            apart as the noises are, −min(d(G(z₁, c), G(z₂, c)) / mean|z₁ − z₂|, 1) with d the
            mean distance, m, between the two balls at 8 equal times of their drag-free
            flights, so the generator does not collapse onto one style per target. 0: off.
        range_weight: weight of the joint-range shortfall of the generated throws' run-up,
            approach and follow-through (`gpn_hil.throw.torch_plan`, rad²): ruckig refuses a
            throw whose path leaves the range, and nothing else in the game says so. 0: off.
        feasibility_weight: weight of `CandidateRefiner.feasibility_shortfall` on the
            generated throws (beyond the paper): how far their run-up, approach and
            follow-through come within 0.05 rad of the joint range and their arm spheres and
            flight within 5 mm of the robot's own torso and pedestal, rad + m, with the
            refiner's analytic gradients. The discriminator alone does not keep a projected
            generator on the feasible part of the repertoire's manifold (docs/models.md).
            0: off.
        projection: end the generator in `LandingProjection` (beyond the paper): each policy's
            release velocities are moved, differentiably, to the nearest ones that land on c,
            so the adversarial game only shapes release poses and flight times, and the
            discriminator judges projected policies. No parameters: the networks are the same.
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
    physics_weight: float = 0.0
    adversarial_loss: str = "bce"
    spectral_norm: bool = False
    diversity_weight: float = 0.0
    range_weight: float = 0.0
    feasibility_weight: float = 0.0
    projection: bool = False
    seed: int = 0
    checkpoint_every: int = 50

    def __post_init__(self) -> None:
        if self.adversarial_loss not in ("bce", "hinge"):
            raise ValueError(
                f"adversarial_loss must be 'bce' or 'hinge', got {self.adversarial_loss!r}"
            )
        if (
            self.generator_steps < 1
            or min(
                self.physics_weight,
                self.landing_weight,
                self.diversity_weight,
                self.range_weight,
                self.feasibility_weight,
            )
            < 0
        ):
            raise ValueError("generator_steps must be ≥ 1 and the loss weights ≥ 0")

    def architecture(self) -> dict:
        """The settings that define the networks' shapes."""
        return {
            "noise_dim": self.noise_dim,
            "hidden": list(self.hidden),
            "spectral_norm": self.spectral_norm,
        }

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
        if config.spectral_norm:
            for index, layer in enumerate(self.net):
                if isinstance(layer, nn.Linear):
                    self.net[index] = nn.utils.parametrizations.spectral_norm(layer)

    def forward(self, policy: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([policy, c], dim=1))[:, 0]


class _Shortfall(torch.autograd.Function):
    """`CandidateRefiner.feasibility_shortfall` as a torch operation: (K, 15) policies → (K,)
    penalties, with the refiner's analytic gradient (computed in float64 on the CPU)."""

    @staticmethod
    def forward(ctx, policies: torch.Tensor, refiner: CandidateRefiner) -> torch.Tensor:
        penalty, gradient = refiner.feasibility_shortfall(policies.detach().cpu().double().numpy())
        ctx.save_for_backward(
            torch.as_tensor(gradient, dtype=policies.dtype, device=policies.device)
        )
        return torch.as_tensor(penalty, dtype=policies.dtype, device=policies.device)

    @staticmethod
    def backward(ctx, grad_penalty: torch.Tensor) -> tuple[torch.Tensor, None]:
        (gradient,) = ctx.saved_tensors
        return grad_penalty[:, None] * gradient, None


class GPNTrainer(PolicyModelTrainer):
    """Trains the GPN with Eq. 2; see `PolicyModelTrainer` for arguments and checkpoints.

    Epoch records: 'g_adversarial', 'landing_error_m' (Eq. 2's head term), 'physics_error_m'
    (the forward model's landing of the policies, when `physics_weight` > 0), 'mode_seeking_ratio'
    (when `diversity_weight` > 0), 'range_shortfall_rad2' (when `range_weight` > 0),
    'feasibility_shortfall' (when `feasibility_weight` > 0), 'd_loss'.
    """

    family = "gpn"

    def _build(self) -> tuple[dict[str, nn.Module], dict[str, torch.optim.Optimizer]]:
        config, device = self.config, self.device
        # Initialised on the CPU (as ever), then moved: the same weights on every device.
        self.generator = Generator(config).to(device)
        self.discriminator = Discriminator(config).to(device)
        betas = (config.beta1, 0.999)
        self.g_opt = torch.optim.Adam(
            self.generator.parameters(), lr=config.learning_rate, betas=betas
        )
        self.d_opt = torch.optim.Adam(
            self.discriminator.parameters(), lr=config.learning_rate, betas=betas
        )
        self._scale = torch.tensor(
            (self.normalizer.landing_high - self.normalizer.landing_low) / 2,
            dtype=torch.float32,
            device=device,
        )
        # The differentiable forward model, for the physics and the mode-seeking terms.
        self._forward = None
        if config.physics_weight > 0 or config.diversity_weight > 0:
            from gpn_hil.throw.torch_model import TorchForwardModel

            self._forward = TorchForwardModel(self.model, dtype=torch.float32, device=device)
        if config.range_weight > 0:
            from gpn_hil.throw.torch_plan import TorchRangeCheck

            self._range = TorchRangeCheck(self.model, device=device)
        self._feasibility = None
        if config.feasibility_weight > 0:
            from gpn_hil.planning.refine import CandidateRefiner

            self._feasibility = CandidateRefiner(self.model)
        self._projection = None
        if config.projection:
            from gpn_hil.throw.landing_projection import LandingProjection

            self._projection = LandingProjection(self.model, dtype=torch.float32, device=device)
        networks = {"generator": self.generator, "discriminator": self.discriminator}
        return networks, {"g_opt": self.g_opt, "d_opt": self.d_opt}

    def _adversarial_generator_loss(self, logits: torch.Tensor) -> torch.Tensor:
        if self.config.adversarial_loss == "hinge":
            return -logits.mean()
        return nn.functional.binary_cross_entropy_with_logits(logits, torch.ones_like(logits))

    def _generate(self, z: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """G(z, c): (K, 15) unit policies (projected onto c if configured), (K, 2) landing head."""
        fake, landing = self.generator(z, c)
        if self._projection is not None:
            projected = self._projection(self.policy_from_unit(fake), self.landing_from_unit(c))
            fake = self.policy_to_unit(projected).clamp(-1.0, 1.0)
        return fake, landing

    def _generator_step(self, index: torch.Tensor) -> dict[str, float]:
        c = self.conditions[index]
        z = torch.randn(len(index), self.config.noise_dim, generator=self.rng, device=self.device)
        fake, landing = self._generate(z, c)
        adversarial = self._adversarial_generator_loss(self.discriminator(fake, c))
        # Eq. 2's reconstruction term, in metres: normalised error × half the area's size.
        landing_error = torch.linalg.norm((landing - c) * self._scale, dim=1).mean()
        loss = adversarial + self.config.landing_weight * landing_error
        record = {"g_adversarial": adversarial.item(), "landing_error_m": landing_error.item()}
        if self._forward is not None and self.config.physics_weight > 0:
            # Where the generated policy really lands (the forward model), against c: this ties
            # the policies themselves to the condition, which Eq. 2's head term never does.
            landed, _ = self._forward.landing(self.policy_from_unit(fake))
            target = self.landing_from_unit(c)
            physics_error = torch.linalg.norm(landed - target, dim=1).mean()
            loss = loss + self.config.physics_weight * physics_error
            record["physics_error_m"] = physics_error.item()
        if self.config.range_weight > 0:
            shortfall = self._range.shortfall(self.policy_from_unit(fake)).mean()
            loss = loss + self.config.range_weight * shortfall
            record["range_shortfall_rad2"] = shortfall.item()
        if self._feasibility is not None:
            shortfall = _Shortfall.apply(self.policy_from_unit(fake), self._feasibility).mean()
            loss = loss + self.config.feasibility_weight * shortfall
            record["feasibility_shortfall"] = shortfall.item()
        if self._forward is not None and self.config.diversity_weight > 0:
            # A second noise for the same conditions: the mode-seeking ratio of the pair, with
            # the distance taken between the two balls' flights (the diversity that is measured).
            other = torch.randn(z.shape, generator=self.rng, device=self.device)
            second, _ = self._generate(other, c)
            flights = self._forward.flight_points(
                self.policy_from_unit(torch.cat([fake, second])), count=8
            )
            apart = torch.linalg.norm(flights[: len(z)] - flights[len(z) :], dim=-1).mean(dim=1)
            ratio = apart / (z - other).abs().mean(dim=1)
            spread = torch.clamp(ratio, max=1.0).mean()
            loss = loss - self.config.diversity_weight * spread
            record["mode_seeking_ratio"] = spread.item()
        self.g_opt.zero_grad()
        loss.backward()
        self.g_opt.step()
        return record

    def _discriminator_step(self, index: torch.Tensor) -> float:
        c, real = self.conditions[index], self.policies[index]
        z = torch.randn(len(index), self.config.noise_dim, generator=self.rng, device=self.device)
        with torch.no_grad():
            fake, _ = self._generate(z, c)
        logits = self.discriminator(torch.cat([real, fake]), torch.cat([c, c]))
        if self.config.adversarial_loss == "hinge":
            n = len(index)
            loss = torch.relu(1 - logits[:n]).mean() + torch.relu(1 + logits[n:]).mean()
        else:
            n = len(index)
            targets = torch.cat(
                [torch.ones(n, device=self.device), torch.zeros(n, device=self.device)]
            )
            loss = nn.functional.binary_cross_entropy_with_logits(logits, targets)
        self.d_opt.zero_grad()
        loss.backward()
        self.d_opt.step()
        return loss.item()

    def sample_unit(
        self, unit_conditions: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        z = torch.randn(
            len(unit_conditions),
            self.config.noise_dim,
            generator=generator,
            device=unit_conditions.device,
        )
        self.generator.eval()
        try:
            with torch.no_grad():
                return self._generate(z, unit_conditions)[0]
        finally:
            self.generator.train()

    def _train_epoch(self, order: torch.Tensor) -> dict[str, float]:
        records: list[dict[str, float]] = []
        d_losses = []
        for index in self.batches(order):
            if self.updates % self.config.generator_steps == 0:
                d_losses.append(self._discriminator_step(index))
            records.append(self._generator_step(index))
            self.updates += 1
        means = {key: float(np.mean([r[key] for r in records])) for key in records[0]}
        return {**means, "d_loss": float(np.mean(d_losses)) if d_losses else float("nan")}


class GPNSampler(PolicySampler):
    """Samples G(z, c); the expected landing is the generator's own landing output (the forward
    model's for projected samples)."""

    config_type = GPNConfig

    def __init__(self, state: dict, meta: dict, project: bool | None = None) -> None:
        super().__init__(state, meta, project)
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
