"""What every generative policy model shares: p(π | c) behind one training and sampling interface.

A family (the paper's GAN in `generative.gpn`, conditional flow matching in `generative.flow`)
supplies its networks, one epoch of training and one draw; this module supplies the rest, so
that client code is identical whichever family a checkpoint holds:

    sampler = load_sampler("gpn_hil/data/gpn.pt")        # or a flow checkpoint
    samples = sampler.sample(targets, 64)                # Samples: (M, n, 15) policies, ...

- `Normalizer`: policies to [−1, 1] by Baxter's limits, landing points by the training area.
- Checkpoints: one format for all families (networks, optimisers, RNG, normaliser, provenance),
  written atomically, refused with a message naming the file and `gpn-hil train` when missing,
  corrupt, from another family, network or dataset.
- `PolicyModelTrainer`: seeded, deterministic, resumable training with a progress bar, on the
  CPU (the default, bit for bit as ever) or a CUDA device (`resolve_device`); checkpoints are
  always written with CPU tensors, so they load anywhere.
- `PolicySampler`: condition checks, extrapolation flags and ranking.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import io
import itertools
import json
import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeVar

import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from tqdm import tqdm

from gpn_hil.files import write_atomic
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.policy import policy_lower_upper, validate_policies

if TYPE_CHECKING:  # imported where first used: it brings the collision geometry
    from gpn_hil.throw.touchdown import TouchdownPoints

CHECKPOINT_FORMAT = "gpn-hil/gpn-checkpoint"
CHECKPOINT_VERSION = 1
# Landing-area occupancy grid used to flag extrapolated conditions, m per cell.
_AREA_CELL = 0.1
# Seeds the noise of every `PolicyModelTrainer.evaluate`, apart from the training stream.
EVALUATION_SEED = 20_240_101
_HINT = "make one with: gpn-hil train"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message names the file and the command to make one."""


# The devices `gpn-hil train --device` offers ("auto": CUDA where torch sees one, else the CPU).
DEVICE_CHOICES = ("cpu", "cuda", "auto")


def resolve_device(device: str | torch.device) -> torch.device:
    """The torch device to train on: "cpu", "cuda" (or "cuda:N"), or "auto" (CUDA when
    `torch.cuda.is_available()`, else the CPU).

    Raises:
        ValueError: CUDA asked for where torch sees none (the message says why), or a device
            that is neither the CPU nor CUDA.
    """
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except RuntimeError as exc:
        raise ValueError(
            f"unknown device {device!r}; use one of {', '.join(DEVICE_CHOICES)}"
        ) from exc
    if resolved.type not in ("cpu", "cuda"):
        raise ValueError(
            f"device {device!r} is not supported; use one of {', '.join(DEVICE_CHOICES)}"
        )
    if resolved.type == "cuda" and not torch.cuda.is_available():
        build = (
            f"torch {torch.__version__} is built without CUDA"
            if torch.version.cuda is None
            else f"torch {torch.__version__} (CUDA {torch.version.cuda}) finds no usable GPU"
        )
        raise ValueError(f"device {device!r}: {build}; use --device cpu (or auto)")
    if resolved.type == "cuda" and (resolved.index or 0) >= torch.cuda.device_count():
        raise ValueError(f"device {device!r}: torch sees {torch.cuda.device_count()} GPU(s)")
    return resolved


def _on_cpu(value: Any) -> Any:
    """`value` (a state dict, nested) with every tensor moved to the CPU (CPU ones as they are)."""
    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, dict):
        moved = copy.copy(value)  # the same type and attributes (a state dict's `_metadata`)
        for key, item in value.items():
            moved[key] = _on_cpu(item)
        return moved
    if isinstance(value, list | tuple):
        return type(value)(_on_cpu(item) for item in value)
    return value


ConfigT = TypeVar("ConfigT", bound="FamilyConfig")


class FamilyConfig(Protocol):
    """What this module needs of a family's (frozen dataclass) config."""

    # A dataclass: `dataclasses.fields` and `replace` work on it.
    __dataclass_fields__: ClassVar[dict[str, Any]]

    # Read-only, as a frozen dataclass's fields are.
    @property
    def seed(self) -> int: ...

    @property
    def epochs(self) -> int: ...

    @property
    def batch_size(self) -> int: ...

    @property
    def checkpoint_every(self) -> int: ...

    def architecture(self) -> dict:
        """The settings that define the networks' shapes."""
        ...

    def signature(self) -> str:
        """Identifies the network definition (see `network_signature`)."""
        ...

    @classmethod
    def from_dict(cls: type[ConfigT], data: dict) -> ConfigT:
        """The config from its checkpointed (JSON) form."""
        ...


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


def network_signature(networks: dict[str, nn.Module]) -> str:
    """Identifies a network definition: the parameter names and shapes of each part."""
    shapes = {
        f"{part}.{name}": list(tensor.shape)
        for part, module in networks.items()
        for name, tensor in module.state_dict().items()
    }
    return hashlib.sha256(json.dumps(shapes, sort_keys=True).encode()).hexdigest()[:16]


def mlp(sizes: list[int], batch_norm: bool, activation: Callable[[], nn.Module]) -> nn.Sequential:
    """Fully connected layers of `sizes`; each hidden one gets (batch norm and) the activation."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(fan_in, fan_out))
        if i < len(sizes) - 2:
            if batch_norm:
                layers.append(nn.BatchNorm1d(fan_out))
            layers.append(activation())
    return nn.Sequential(*layers)


@dataclass(frozen=True)
class LandingArea:
    """Where training landing points lie: a 10 cm occupancy grid, dilated by one cell. A
    condition in an empty cell is an extrapolation.

    Attributes:
        origin: (2,) corner of cell (0, 0), m. occupied: (X, Y) bool grid.
    """

    origin: np.ndarray
    occupied: np.ndarray

    @classmethod
    def of(cls, landing: np.ndarray) -> LandingArea:
        """The area of (N, 2) landing points."""
        low = np.floor(landing.min(axis=0) / _AREA_CELL) * _AREA_CELL - _AREA_CELL
        cells = np.floor((landing - low) / _AREA_CELL).astype(int)
        grid = np.zeros(cells.max(axis=0) + 2, dtype=bool)
        grid[cells[:, 0], cells[:, 1]] = True
        dilated = grid.copy()
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                dilated |= np.roll(np.roll(grid, dx, axis=0), dy, axis=1)
        return cls(low, dilated)

    def to_dict(self) -> dict:
        return {"origin": np.asarray(self.origin).tolist(), "occupied": self.occupied.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> LandingArea:
        return cls(np.asarray(data["origin"], float), np.asarray(data["occupied"], dtype=bool))

    def describe(self, point: np.ndarray) -> str:
        """Where the area is, for someone whose (2,) `point` lies outside it: its x and y
        extent and its cell centre nearest to `point`."""
        centres = self.origin + (np.argwhere(self.occupied) + 0.5) * _AREA_CELL
        low, high = centres.min(axis=0) - _AREA_CELL / 2, centres.max(axis=0) + _AREA_CELL / 2
        nearest = centres[np.argmin(np.linalg.norm(centres - np.asarray(point, float), axis=1))]
        return (
            f"x {low[0]:.2f}…{high[0]:.2f} m, y {low[1]:.2f}…{high[1]:.2f} m, not all of it; "
            f"the nearest point in it is ({nearest[0]:.2f}, {nearest[1]:.2f})"
        )

    def central_point(self) -> np.ndarray:
        """(2,) m: the centre of the area's cell nearest the centroid of its cells (inside it)."""
        centres = self.origin + (np.argwhere(self.occupied) + 0.5) * _AREA_CELL
        return centres[np.argmin(np.linalg.norm(centres - centres.mean(axis=0), axis=1))]

    def outside(self, conditions: np.ndarray) -> np.ndarray:
        """(M,) whether each (M, 2) condition lies outside the area."""
        cells = np.floor((conditions - self.origin) / _AREA_CELL).astype(int)
        inside = ((cells >= 0) & (cells < self.occupied.shape)).all(axis=1)
        result = np.ones(len(conditions), dtype=bool)
        result[inside] = ~self.occupied[cells[inside, 0], cells[inside, 1]]
        return result


def _check_training_data(policies: np.ndarray, landing: np.ndarray, model: BaxterModel) -> None:
    if landing.ndim != 2 or landing.shape[1] != 2 or len(landing) != len(policies):
        raise ValueError(
            f"need (N, 15) policies and (N, 2) landing points, got {policies.shape} and "
            f"{landing.shape}"
        )
    validate_policies(policies, model)
    if not np.isfinite(landing).all():
        raise ValueError("landing points must be finite (drop episodes that did not land)")


def read_checkpoint(path: str | Path) -> tuple[dict, dict]:
    """Read a checkpoint of any family: (state, meta). Checks the format and version only; the
    family's definition is checked by `check_definition`.

    Raises:
        CheckpointError: missing, corrupt or another format, naming the file and `gpn-hil train`.
    """
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        meta = json.loads(state["meta"])
    except FileNotFoundError as exc:
        raise CheckpointError(f"{path} does not exist; {_HINT}") from exc
    except Exception as exc:  # torch raises many types for truncated or foreign files
        raise CheckpointError(f"{path} is not a readable GPN checkpoint ({exc}); {_HINT}") from exc
    if meta.get("format") != CHECKPOINT_FORMAT or meta.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} v{CHECKPOINT_VERSION}; {_HINT}")
    # A checkpoint names its family; the shipped GPN predates the field.
    meta.setdefault("model", "gpn")
    return state, meta


def check_definition(
    path: str | Path, meta: dict, config_type: type[FamilyConfig], architecture: dict | None = None
) -> FamilyConfig:
    """The checkpoint's config, if this code's networks of its family can load it.

    Args:
        path: the checkpoint file (for messages). meta: its metadata (`read_checkpoint`).
        config_type: the family's config class.
        architecture: if given, the network shape settings the caller expects.

    Raises:
        CheckpointError: a network definition that does not match `architecture` or this code's.
    """
    config = config_type.from_dict(meta["config"])
    if architecture is not None and config.architecture() != architecture:
        raise CheckpointError(
            f"{path} holds a network {config.architecture()}, not the requested {architecture}; "
            f"{_HINT}"
        )
    if meta["model_signature"] != config.signature():
        raise CheckpointError(
            f"{path} was written by a different model definition (signature "
            f"{meta['model_signature']}, this code {config.signature()}); {_HINT}"
        )
    return config


class PolicyModelTrainer(ABC):
    """Trains a generative policy model on (policy, landing point) pairs, resumably.

    A family sets `family`, builds its networks and optimisers in `_build` and implements
    `_train_epoch`; everything else (data checks, normalisation, seeding, checkpoints, resume,
    progress bar) is here.

    Args:
        policies: (N, 15) training policies.
        landing: (N, 2) their landing points, m.
        config: the family's `FamilyConfig`.
        model: the Baxter model (policy limits).
        device: where the data, networks, noise and differentiable physics live (see
            `resolve_device`; "auto" picks CUDA where there is one). The networks are
            initialised on the CPU whatever the device, and the default "cpu" trains exactly as
            before there was a choice. On CUDA the run is deterministic on that GPU and torch
            build (cuBLAS is given a fixed workspace, `CUBLAS_WORKSPACE_CONFIG`), but its noise
            stream is CUDA's: it does not reproduce a CPU run, and resumes only on CUDA.

    Raises:
        ValueError: a device that cannot be used (`resolve_device`).
    """

    family: ClassVar[str]

    def __init__(
        self,
        policies: np.ndarray,
        landing: np.ndarray,
        config: Any,
        model: BaxterModel,
        device: str | torch.device = "cpu",
    ) -> None:
        self.device = resolve_device(device)
        policies, landing = np.asarray(policies, float), np.asarray(landing, float)
        _check_training_data(policies, landing, model)
        self.model = model
        self.config = config
        self.checksum = dataset_checksum(policies, landing)
        low, high = policy_lower_upper(model)
        margin = 0.05 * (landing.max(axis=0) - landing.min(axis=0))
        self.normalizer = Normalizer(
            low, high, landing.min(axis=0) - margin, landing.max(axis=0) + margin
        )
        self.area = LandingArea.of(landing)
        if self.device.type == "cuda":
            # Deterministic cuBLAS needs a fixed workspace, set before its first use.
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True)
        torch.manual_seed(config.seed)
        # Built (and so initialised) on the CPU, then moved: `_build` puts them on `self.device`.
        self.networks, self.optimizers = self._build()
        self.rng = torch.Generator(device=self.device).manual_seed(config.seed)
        self.policies = torch.tensor(
            self.normalizer.policy_to_unit(policies), dtype=torch.float32, device=self.device
        )
        self.conditions = torch.tensor(
            self.normalizer.landing_to_unit(landing), dtype=torch.float32, device=self.device
        )
        self.epoch = 0
        self.updates = 0
        self.history: list[dict[str, float]] = []

    @abstractmethod
    def _build(self) -> tuple[dict[str, nn.Module], dict[str, torch.optim.Optimizer]]:
        """The networks and optimisers, by the names their state is checkpointed under: each
        network built on the CPU (the global RNG, seeded) and moved to `self.device` before its
        optimiser is made, with any physics modules on `self.device` too."""

    @abstractmethod
    def _train_epoch(self, order: torch.Tensor) -> dict[str, float]:
        """One pass over the data in `order` (a permutation of N); returns mean losses."""

    @abstractmethod
    def sample_unit(
        self, unit_conditions: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        """(K, 15) unit policies drawn by the model in training for (K, 2) unit conditions,
        with noise from `generator` (never the training stream, so evaluating changes nothing),
        all on `self.device`."""

    def policy_from_unit(self, unit: torch.Tensor) -> torch.Tensor:
        """`Normalizer.policy_from_unit` in torch, differentiable: (K, 15) → (K, 15)."""
        low = torch.as_tensor(self.normalizer.policy_low, dtype=unit.dtype, device=unit.device)
        high = torch.as_tensor(self.normalizer.policy_high, dtype=unit.dtype, device=unit.device)
        return low + (unit + 1) / 2 * (high - low)

    def policy_to_unit(self, policies: torch.Tensor) -> torch.Tensor:
        """`Normalizer.policy_to_unit` in torch, differentiable: (K, 15) → (K, 15)."""
        low, high = (
            torch.as_tensor(bound, dtype=policies.dtype, device=policies.device)
            for bound in (self.normalizer.policy_low, self.normalizer.policy_high)
        )
        return 2 * (policies - low) / (high - low) - 1

    def landing_from_unit(self, unit: torch.Tensor) -> torch.Tensor:
        """`Normalizer.landing_from_unit` in torch: (K, 2) → (K, 2) m."""
        low = torch.as_tensor(self.normalizer.landing_low, dtype=unit.dtype, device=unit.device)
        high = torch.as_tensor(self.normalizer.landing_high, dtype=unit.dtype, device=unit.device)
        return low + (unit + 1) / 2 * (high - low)

    def evaluate(self, targets: int = 25, per_target: int = 10) -> dict[str, float]:
        """How the model does now, by the forward model (no emulator): for `targets` training
        landing points (the same ones every time), `per_target` samples each.

        Returns:
            'eval_rmse_m': landing RMSE against the condition, per target, median;
            'eval_diversity_m': the paper's flight diversity per target, median;
            'eval_executable': the share of the samples ruckig retimes (inside every limit).
        """
        from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
        from gpn_hil.throw.forward_model import ForwardModel
        from gpn_hil.throw.measures import diversity, rmse

        chosen = torch.linspace(0, len(self.conditions) - 1, targets).long()
        unit = self.conditions[chosen].repeat_interleave(per_target, dim=0)
        noise = torch.Generator(device=self.device).manual_seed(EVALUATION_SEED)
        policies = self.normalizer.policy_from_unit(
            self.sample_unit(unit, noise).double().cpu().numpy()
        )
        forward = ForwardModel(self.model)
        prediction = forward.predict(policies, validate=False)
        flights = forward.ball_waypoints(prediction).reshape(targets, per_target, -1, 3)
        goal = self.normalizer.landing_from_unit(unit.double().cpu().numpy())
        errors = np.linalg.norm(prediction.landing - goal, axis=1).reshape(targets, per_target)
        retimed = ThrowRetimer(self.model).retime_many(policies)
        return {
            "eval_rmse_m": float(np.median([rmse(e) for e in errors])),
            "eval_diversity_m": float(np.median([diversity(f) for f in flights])),
            "eval_executable": float(np.mean([isinstance(t, RetimedThrow) for t in retimed])),
        }

    def batches(self, order: torch.Tensor) -> Iterator[torch.Tensor]:
        """Full batches of indices over `order` (a ragged tail is dropped, as the paper's)."""
        batch = self.config.batch_size
        for start in range(0, len(order) - batch + 1, batch):
            yield order[start : start + batch]

    def train(
        self,
        epochs: int | None = None,
        checkpoint: str | Path | None = None,
        progress: bool = True,
        evaluate_every: int = 0,
    ) -> list[dict[str, float]]:
        """Train up to `epochs` in total (default: the config's), checkpointing as configured.

        Args:
            evaluate_every: every this many epochs (and at the last), add `evaluate()`'s
                landing RMSE and diversity to the epoch's record (0: never), so a collapse of
                diversity shows in the training curve.

        Returns:
            One record per epoch: 'epoch' and the family's mean losses (and the evaluation).
        """
        target = self.config.epochs if epochs is None else epochs
        for network in self.networks.values():
            network.train()
        bar = tqdm(
            range(self.epoch, target),
            desc=f"{self.family} training",
            unit="epoch",
            disable=not progress,
            mininterval=1.0,
        )
        for _ in bar:
            order = torch.randperm(len(self.policies), generator=self.rng, device=self.device)
            losses = self._train_epoch(order)
            self.epoch += 1
            record = {"epoch": self.epoch, **losses}
            if evaluate_every and (self.epoch % evaluate_every == 0 or self.epoch == target):
                record.update(self.evaluate())
            self.history.append(record)
            bar.set_postfix({k: f"{v:.3f}" for k, v in losses.items()}, refresh=False)
            if checkpoint is not None and (
                self.epoch % self.config.checkpoint_every == 0 or self.epoch == target
            ):
                self.save(checkpoint)
        return self.history

    def save(self, path: str | Path) -> Path:
        """Write a checkpoint atomically: networks, optimisers, RNG, normaliser, provenance (the
        device trained on among it). Every tensor is written on the CPU, so that a checkpoint
        from a GPU loads on a machine without one."""
        from gpn_hil.provenance import code_version

        meta = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "model": self.family,
            "config": asdict(self.config),
            "model_signature": self.config.signature(),
            "dataset_sha256": self.checksum,
            "code_version": code_version(),
            "device": str(self.device),
            "epoch": self.epoch,
            "updates": self.updates,
            "normalizer": self.normalizer.to_dict(),
            "area": self.area.to_dict(),
            "history": self.history,
        }
        state: dict[str, Any] = {"meta": json.dumps(meta), "rng": self.rng.get_state().cpu()}
        state.update({name: _on_cpu(net.state_dict()) for name, net in self.networks.items()})
        state.update({name: _on_cpu(opt.state_dict()) for name, opt in self.optimizers.items()})
        buffer = io.BytesIO()
        torch.save(state, buffer)
        path = Path(path)
        write_atomic(path, lambda handle: handle.write(buffer.getvalue()))
        return path

    def resume(self, path: str | Path) -> None:
        """Continue from a checkpoint of this same family, configuration, dataset and kind of
        device (a CPU noise stream cannot continue on CUDA, nor the other way round)."""
        state, meta = read_checkpoint(path)
        if meta["model"] != self.family:
            raise CheckpointError(
                f"{path} holds a {meta['model']} model, not {self.family}; "
                f"train afresh with gpn-hil train --model {self.family}"
            )
        check_definition(path, meta, type(self.config), self.config.architecture())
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
        # Checkpoints from before the choice of device were all trained on the CPU.
        trained_on = torch.device(meta.get("device", "cpu"))
        if trained_on.type != self.device.type:
            raise CheckpointError(
                f"{path} was trained on {trained_on.type}, whose noise stream continues only "
                f"there: resume it with --device {trained_on.type}"
            )
        for name, network in self.networks.items():
            network.load_state_dict(state[name])
        for name, optimizer in self.optimizers.items():
            optimizer.load_state_dict(state[name])
        self.rng.set_state(state["rng"])
        self.epoch, self.updates, self.history = meta["epoch"], meta["updates"], meta["history"]


class Samples:
    """Policies sampled for M conditions, n each.

    Attributes:
        policies: (M, n, 15), all inside Baxter's limits.
        landing: (M, n, 2) the landing point expected for each, m (the GPN's own landing head;
            the forward model's prediction for families without one and for projected samples,
            made on first use: a refining planner never asks, and so does not pay for it).
        extrapolated: (M,) True where a condition lies outside the training landing area.
    """

    def __init__(
        self,
        policies: np.ndarray,
        landing: np.ndarray | Callable[[], np.ndarray],
        extrapolated: np.ndarray,
    ) -> None:
        """`landing`: the (M, n, 2) array, or a function that makes it when first asked for."""
        self.policies, self.extrapolated = policies, extrapolated
        self._landing = landing

    @property
    def landing(self) -> np.ndarray:
        if callable(self._landing):
            self._landing = self._landing()
        return self._landing

    def __reduce__(self):
        # Pickled (to a worker process) with its landing made: a closure does not travel.
        return (type(self), (self.policies, self.landing, self.extrapolated))

    def ranked(self, conditions: np.ndarray) -> np.ndarray:
        """(M, n) indices ordering each condition's samples by predicted landing error."""
        error = np.linalg.norm(self.landing - np.atleast_2d(conditions)[:, None, :], axis=-1)
        return np.argsort(error, axis=1, kind="stable")


def checked_conditions(conditions: npt.ArrayLike, n: int) -> np.ndarray:
    """(M, 2) float conditions from (2,) or (M, 2) input.

    Raises:
        ValueError: wrong shape, non-finite values, or n < 1.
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
    return conditions


@functools.cache
def _touchdown_points() -> TouchdownPoints:
    """Where every projecting sampler aims, as the default refiner does: built once per process
    (the robot's collision model), not per sampler."""
    from gpn_hil.throw.touchdown import TouchdownPoints

    return TouchdownPoints(BaxterModel())


class PolicySampler(ABC):
    """Draws policies for landing points from a trained model of any family.

    Args:
        state, meta: a checkpoint as `read_checkpoint` returns it.
        project: move every sample onto its condition with `LandingProjection` (the least
            change of release velocities that lands it there, drag-free). None: as the model
            was trained (`trained_with_projection`); True on a model trained without it is
            guidance at sampling time; False on one trained with it shows the raw proposals.
            Where a ball cannot touch down on the condition clear of the robot's own pedestal,
            the projection lands it at a point beside it where it can
            (`gpn_hil.throw.touchdown`, where refinement aims too), not into the pedestal.
    """

    config_type: ClassVar[type[FamilyConfig]]

    def __init__(self, state: dict, meta: dict, project: bool | None = None) -> None:
        self.meta = meta
        self.config: Any = self.config_type.from_dict(meta["config"])
        self.normalizer = Normalizer.from_dict(meta["normalizer"])
        self.area = LandingArea.from_dict(meta["area"])
        self.project = self.trained_with_projection if project is None else project
        self._projection: Any = None

    @property
    def trained_with_projection(self) -> bool:
        """Whether the model learnt with `LandingProjection` as its last layer (then it samples
        with it unless told otherwise)."""
        return bool(getattr(self.config, "projection", False))

    def _project(self, policies: np.ndarray, conditions: np.ndarray, n: int) -> np.ndarray:
        """(M·n, 15) policies, n per condition in order, moved by `LandingProjection`
        (float64) onto the (M, 2) conditions' touchdown points."""
        from gpn_hil.throw.landing_projection import LandingProjection

        if self._projection is None:
            self._projection = LandingProjection(BaxterModel(), dtype=torch.float64)
        aim = _touchdown_points().aim
        aims = np.repeat([aim(c) for c in conditions], n, axis=0)
        projected = self._projection(torch.as_tensor(policies), torch.as_tensor(aims))
        return np.clip(projected.numpy(), self.normalizer.policy_low, self.normalizer.policy_high)

    @abstractmethod
    def _draw(
        self, unit_conditions: torch.Tensor, rng: torch.Generator | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """(K, 15) unit policies for (K, 2) unit conditions, and (K, 2) unit landings or None."""

    def is_extrapolation(self, conditions: np.ndarray) -> np.ndarray:
        """(M,) whether each (M, 2) condition lies outside the training landing area."""
        return self.area.outside(conditions)

    def sample(self, conditions: np.ndarray, n: int, seed: int | None = None) -> Samples:
        """n policies for each condition.

        Args:
            conditions: (2,) or (M, 2) landing points, m.
            n: samples per condition.
            seed: seeds the noise; None draws fresh noise.

        Raises:
            ValueError: wrong shape or non-finite conditions, or n < 1.
        """
        conditions = checked_conditions(conditions, n)
        m = len(conditions)
        rng = torch.Generator().manual_seed(seed) if seed is not None else None
        unit = torch.tensor(
            np.repeat(self.normalizer.landing_to_unit(conditions), n, axis=0), dtype=torch.float32
        )
        with torch.no_grad():
            unit_policy, unit_landing = self._draw(unit, rng)
        policies = self.normalizer.policy_from_unit(unit_policy.astype(float))
        if self.project:
            # The landing head (if any) described the unprojected proposal: predict afresh.
            policies, unit_landing = self._project(policies, conditions, n), None
        landing: np.ndarray | Callable[[], np.ndarray]
        if unit_landing is None:
            drawn = policies.copy()  # as drawn, whatever a caller does to `Samples.policies`

            def landing() -> np.ndarray:
                return self._forward_model.predict(drawn, validate=False).landing.reshape(m, n, 2)

        else:
            landing = self.normalizer.landing_from_unit(unit_landing.astype(float)).reshape(m, n, 2)
        return Samples(policies.reshape(m, n, 15), landing, self.is_extrapolation(conditions))

    @property
    def _forward_model(self):
        from gpn_hil.throw.forward_model import ForwardModel

        if not hasattr(self, "_forward"):
            self._forward = ForwardModel(BaxterModel())
        return self._forward


@dataclass(frozen=True)
class ModelFamily:
    """One generative family as the registry (`gpn_hil.learning.generative.FAMILIES`) holds it.

    Attributes:
        name: what checkpoints and `gpn-hil train --model` call it.
        config: its `FamilyConfig` class. trainer: its `PolicyModelTrainer`. sampler: its
            `PolicySampler`.
    """

    name: str
    config: type[FamilyConfig]
    trainer: type[PolicyModelTrainer]
    sampler: type[PolicySampler]
