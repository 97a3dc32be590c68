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

import hashlib
import io
import itertools
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from gpn_hil.baxter import BaxterModel
from gpn_hil.files import write_atomic
from gpn_hil.policy import policy_lower_upper

CHECKPOINT_FORMAT = "gpn-hil/gpn-checkpoint"
CHECKPOINT_VERSION = 1
# Landing-area occupancy grid used to flag extrapolated conditions, m per cell.
_AREA_CELL = 0.1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message names the file and the command to make one."""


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


def _mlp(sizes: list[int], batch_norm: bool, activation: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(fan_in, fan_out))
        if i < len(sizes) - 2:
            if batch_norm:
                layers.append(nn.BatchNorm1d(fan_out))
            layers.append(activation())
    return nn.Sequential(*layers)


class Generator(nn.Module):
    """G(z, c) → (policy in [−1, 1]^15, expected landing in normalised coordinates)."""

    def __init__(self, config: GPNConfig) -> None:
        super().__init__()
        self.net = _mlp([config.noise_dim + 2, *config.hidden, 17], True, nn.ReLU)

    def forward(self, z: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(torch.cat([z, c], dim=1))
        return torch.tanh(out[:, :15]), out[:, 15:]


class Discriminator(nn.Module):
    """D(π, c) → logit that (π, c) comes from the repertoire."""

    def __init__(self, config: GPNConfig) -> None:
        super().__init__()
        self.net = _mlp([15 + 2, *config.hidden, 1], False, lambda: nn.LeakyReLU(0.2))

    def forward(self, policy: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([policy, c], dim=1))[:, 0]


@dataclass(frozen=True)
class Normalizer:
    """Maps policies to [−1, 1] by Baxter's limits and landings to [−1, 1] by the training area.

    Attributes:
        policy_low, policy_high: (15,) box of valid policies.
        landing_low, landing_high: (2,) bounding box of the training landing points, m.
    """

    policy_low: np.ndarray
    policy_high: np.ndarray
    landing_low: np.ndarray
    landing_high: np.ndarray

    def policy_to_unit(self, policies: np.ndarray) -> np.ndarray:
        return 2 * (policies - self.policy_low) / (self.policy_high - self.policy_low) - 1

    def policy_from_unit(self, unit: np.ndarray) -> np.ndarray:
        policies = self.policy_low + (unit + 1) / 2 * (self.policy_high - self.policy_low)
        return np.clip(policies, self.policy_low, self.policy_high)  # float rounding at ±1

    def landing_to_unit(self, landing: np.ndarray) -> np.ndarray:
        return 2 * (landing - self.landing_low) / (self.landing_high - self.landing_low) - 1

    def landing_from_unit(self, unit: np.ndarray) -> np.ndarray:
        return self.landing_low + (unit + 1) / 2 * (self.landing_high - self.landing_low)

    def to_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> Normalizer:
        return cls(**{k: np.asarray(v, float) for k, v in data.items()})


def dataset_checksum(policies: np.ndarray, landing: np.ndarray) -> str:
    """SHA-256 of the training arrays (float64, C order)."""
    digest = hashlib.sha256()
    for array in (policies, landing):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return digest.hexdigest()


def model_signature(config: GPNConfig) -> str:
    """Identifies the network definition: parameter names and shapes of G and D."""
    shapes = {
        name: list(tensor.shape)
        for part, module in (("G", Generator(config)), ("D", Discriminator(config)))
        for name, tensor in ((f"{part}.{n}", t) for n, t in module.state_dict().items())
    }
    return hashlib.sha256(json.dumps(shapes, sort_keys=True).encode()).hexdigest()[:16]


def _landing_area(landing: np.ndarray) -> dict:
    # Occupancy of the training landing points on a 10 cm grid, dilated by one cell: a condition
    # in an empty cell is an extrapolation.
    low = np.floor(landing.min(axis=0) / _AREA_CELL) * _AREA_CELL - _AREA_CELL
    cells = np.floor((landing - low) / _AREA_CELL).astype(int)
    shape = cells.max(axis=0) + 2
    grid = np.zeros(shape, dtype=bool)
    grid[cells[:, 0], cells[:, 1]] = True
    dilated = grid.copy()
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            dilated |= np.roll(np.roll(grid, dx, axis=0), dy, axis=1)
    return {"origin": low.tolist(), "occupied": dilated.tolist()}


def _check_training_data(policies: np.ndarray, landing: np.ndarray, model: BaxterModel) -> None:
    from gpn_hil.policy import validate_policies

    if landing.ndim != 2 or landing.shape[1] != 2 or len(landing) != len(policies):
        raise ValueError(
            f"need (N, 15) policies and (N, 2) landing points, got {policies.shape} and "
            f"{landing.shape}"
        )
    validate_policies(policies, model)
    if not np.isfinite(landing).all():
        raise ValueError("landing points must be finite (drop episodes that did not land)")


class GPNTrainer:
    """Trains a GPN on (policy, landing point) pairs, resumably.

    Args:
        policies: (N, 15) training policies.
        landing: (N, 2) their landing points, m.
        config: `GPNConfig`.
        model: the Baxter model (policy limits).
    """

    def __init__(
        self, policies: np.ndarray, landing: np.ndarray, config: GPNConfig, model: BaxterModel
    ) -> None:
        policies, landing = np.asarray(policies, float), np.asarray(landing, float)
        _check_training_data(policies, landing, model)
        self.config = config
        self.checksum = dataset_checksum(policies, landing)
        low, high = policy_lower_upper(model)
        margin = 0.05 * (landing.max(axis=0) - landing.min(axis=0))
        self.normalizer = Normalizer(
            low, high, landing.min(axis=0) - margin, landing.max(axis=0) + margin
        )
        self.area = _landing_area(landing)
        torch.use_deterministic_algorithms(True)
        torch.manual_seed(config.seed)
        self.generator, self.discriminator = Generator(config), Discriminator(config)
        betas = (config.beta1, 0.999)
        self.g_opt = torch.optim.Adam(
            self.generator.parameters(), lr=config.learning_rate, betas=betas
        )
        self.d_opt = torch.optim.Adam(
            self.discriminator.parameters(), lr=config.learning_rate, betas=betas
        )
        self.rng = torch.Generator().manual_seed(config.seed)
        self.policies = torch.tensor(self.normalizer.policy_to_unit(policies), dtype=torch.float32)
        self.conditions = torch.tensor(
            self.normalizer.landing_to_unit(landing), dtype=torch.float32
        )
        self.landing_m = torch.tensor(landing, dtype=torch.float32)
        self._scale = torch.tensor(
            (self.normalizer.landing_high - self.normalizer.landing_low) / 2, dtype=torch.float32
        )
        self.epoch = 0
        self.updates = 0
        self.history: list[dict[str, float]] = []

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

    def train(
        self,
        epochs: int | None = None,
        checkpoint: str | Path | None = None,
        progress: bool = True,
    ) -> list[dict[str, float]]:
        """Train up to `epochs` in total (default: the config's), checkpointing as configured.

        Returns:
            Per-epoch mean losses: 'g_adversarial', 'landing_error_m', 'd_loss'.
        """
        target = self.config.epochs if epochs is None else epochs
        self.generator.train()
        self.discriminator.train()
        n, batch = len(self.policies), self.config.batch_size
        bar = tqdm(
            range(self.epoch, target),
            desc="GPN training",
            unit="epoch",
            disable=not progress,
            mininterval=1.0,
        )
        for _ in bar:
            order = torch.randperm(n, generator=self.rng)
            g_losses, landing_errors, d_losses = [], [], []
            for start in range(0, n - batch + 1, batch):
                index = order[start : start + batch]
                if self.updates % self.config.generator_steps == 0:
                    d_losses.append(self._discriminator_step(index))
                adversarial, landing_error = self._generator_step(index)
                g_losses.append(adversarial)
                landing_errors.append(landing_error)
                self.updates += 1
            self.epoch += 1
            record = {
                "epoch": self.epoch,
                "g_adversarial": float(np.mean(g_losses)),
                "landing_error_m": float(np.mean(landing_errors)),
                "d_loss": float(np.mean(d_losses)) if d_losses else float("nan"),
            }
            self.history.append(record)
            bar.set_postfix(
                g=f"{record['g_adversarial']:.3f}",
                d=f"{record['d_loss']:.3f}",
                landing=f"{record['landing_error_m']:.3f} m",
            )
            if checkpoint is not None and (
                self.epoch % self.config.checkpoint_every == 0 or self.epoch == target
            ):
                self.save(checkpoint)
        return self.history

    def save(self, path: str | Path) -> Path:
        """Write a checkpoint atomically: networks, optimisers, RNG, normaliser, provenance."""
        from gpn_hil.collect import code_version

        meta = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": asdict(self.config),
            "model_signature": model_signature(self.config),
            "dataset_sha256": self.checksum,
            "code_version": code_version(),
            "epoch": self.epoch,
            "updates": self.updates,
            "normalizer": self.normalizer.to_dict(),
            "area": self.area,
            "history": self.history,
        }
        state = {
            "meta": json.dumps(meta),
            "generator": self.generator.state_dict(),
            "discriminator": self.discriminator.state_dict(),
            "g_opt": self.g_opt.state_dict(),
            "d_opt": self.d_opt.state_dict(),
            "rng": self.rng.get_state(),
        }
        buffer = io.BytesIO()
        torch.save(state, buffer)
        path = Path(path)
        write_atomic(path, lambda handle: handle.write(buffer.getvalue()))
        return path

    def resume(self, path: str | Path) -> None:
        """Continue from a checkpoint of this same configuration and dataset."""
        state, meta = load_checkpoint(path, self.config.architecture())
        if meta["dataset_sha256"] != self.checksum:
            raise CheckpointError(
                f"{path} was trained on another dataset (sha256 {meta['dataset_sha256'][:12]}…, "
                f"this one {self.checksum[:12]}…); train afresh with gpn-hil train"
            )

        # The run may be extended (more epochs) or checkpointed differently; nothing else.
        def schedule(config: dict) -> dict:
            return {k: v for k, v in config.items() if k not in ("epochs", "checkpoint_every")}

        if schedule(meta["config"]) != schedule(json.loads(json.dumps(asdict(self.config)))):
            raise CheckpointError(f"{path} was trained with other settings: {meta['config']}")
        self.generator.load_state_dict(state["generator"])
        self.discriminator.load_state_dict(state["discriminator"])
        self.g_opt.load_state_dict(state["g_opt"])
        self.d_opt.load_state_dict(state["d_opt"])
        self.rng.set_state(state["rng"])
        self.epoch, self.updates, self.history = meta["epoch"], meta["updates"], meta["history"]


def load_checkpoint(path: str | Path, architecture: dict | None = None) -> tuple[dict, dict]:
    """Read a checkpoint: (state, meta). Checks format, version and the model definition.

    Raises:
        CheckpointError: missing, corrupt, another format, or a network definition that does not
            match `architecture` (or this code's) — naming the file and `gpn-hil train`.
    """
    path = Path(path)
    hint = "make one with: gpn-hil train"
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        meta = json.loads(state["meta"])
    except FileNotFoundError as exc:
        raise CheckpointError(f"{path} does not exist; {hint}") from exc
    except Exception as exc:  # torch raises many types for truncated or foreign files
        raise CheckpointError(f"{path} is not a readable GPN checkpoint ({exc}); {hint}") from exc
    if meta.get("format") != CHECKPOINT_FORMAT or meta.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} v{CHECKPOINT_VERSION}; {hint}")
    config = GPNConfig(**{**meta["config"], "hidden": tuple(meta["config"]["hidden"])})
    if architecture is not None and config.architecture() != architecture:
        raise CheckpointError(
            f"{path} holds a network {config.architecture()}, not the requested {architecture}; "
            f"{hint}"
        )
    if meta["model_signature"] != model_signature(config):
        raise CheckpointError(
            f"{path} was written by a different model definition (signature "
            f"{meta['model_signature']}, this code {model_signature(config)}); {hint}"
        )
    return state, meta


@dataclass(frozen=True)
class Samples:
    """Policies sampled for M conditions, n each.

    Attributes:
        policies: (M, n, 15), all inside Baxter's limits.
        landing: (M, n, 2) the landing point the generator expects for each, m.
        extrapolated: (M,) True where a condition lies outside the training landing area.
    """

    policies: np.ndarray
    landing: np.ndarray
    extrapolated: np.ndarray

    def ranked(self, conditions: np.ndarray) -> np.ndarray:
        """(M, n) indices ordering each condition's samples by predicted landing error."""
        error = np.linalg.norm(self.landing - np.atleast_2d(conditions)[:, None, :], axis=-1)
        return np.argsort(error, axis=1, kind="stable")


class GPNSampler:
    """Draws policies from a trained generator.

    Args:
        path: checkpoint written by `gpn-hil train`.
    """

    def __init__(self, path: str | Path) -> None:
        state, meta = load_checkpoint(path)
        self.config = GPNConfig(**{**meta["config"], "hidden": tuple(meta["config"]["hidden"])})
        self.meta = meta
        self.normalizer = Normalizer.from_dict(meta["normalizer"])
        self._origin = np.asarray(meta["area"]["origin"])
        self._occupied = np.asarray(meta["area"]["occupied"], dtype=bool)
        self.generator = Generator(self.config)
        self.generator.load_state_dict(state["generator"])
        self.generator.eval()

    def is_extrapolation(self, conditions: np.ndarray) -> np.ndarray:
        """(M,) whether each (M, 2) condition lies outside the training landing area."""
        cells = np.floor((conditions - self._origin) / _AREA_CELL).astype(int)
        inside = ((cells >= 0) & (cells < self._occupied.shape)).all(axis=1)
        result = np.ones(len(conditions), dtype=bool)
        result[inside] = ~self._occupied[cells[inside, 0], cells[inside, 1]]
        return result

    def sample(self, conditions: np.ndarray, n: int, seed: int | None = None) -> Samples:
        """n policies for each condition.

        Args:
            conditions: (2,) or (M, 2) landing points, m.
            n: samples per condition.
            seed: seeds the noise; None draws fresh noise.

        Raises:
            ValueError: wrong shape or non-finite conditions, or n < 1.
        """
        conditions = np.asarray(conditions, dtype=float)
        if conditions.ndim == 1:
            conditions = conditions[None]
        if conditions.ndim != 2 or conditions.shape[1] != 2:
            raise ValueError(
                f"conditions must be (2,) or (M, 2) landing points, got {conditions.shape}"
            )
        if not np.isfinite(conditions).all():
            raise ValueError("conditions must be finite landing points (got NaN or inf)")
        if n < 1:
            raise ValueError(f"n must be at least 1, got {n}")
        m = len(conditions)
        rng = torch.Generator().manual_seed(seed) if seed is not None else None
        z = torch.randn(m * n, self.config.noise_dim, generator=rng)
        c = torch.tensor(
            np.repeat(self.normalizer.landing_to_unit(conditions), n, axis=0), dtype=torch.float32
        )
        with torch.no_grad():
            unit_policy, unit_landing = self.generator(z, c)
        policies = self.normalizer.policy_from_unit(unit_policy.numpy().astype(float))
        landing = self.normalizer.landing_from_unit(unit_landing.numpy().astype(float))
        return Samples(
            policies.reshape(m, n, 15), landing.reshape(m, n, 2), self.is_extrapolation(conditions)
        )
