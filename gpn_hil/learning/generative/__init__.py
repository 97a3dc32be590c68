"""Generative policy models p(π | c), one module per family, picked by name from `FAMILIES`.

    sampler = load_sampler(shipped.FLOW)                 # whichever family the file holds
    samples = sampler.sample(targets, 64)                # Samples: (M, n, 15) policies, ...
    gpn = family("gpn")                                  # a ModelFamily
    trainer = gpn.trainer(policies, landing, gpn.config(epochs=10), model)

To add a family: one module defining its config (a `base.FamilyConfig`), `PolicyModelTrainer`
and `PolicySampler` subclasses and `FAMILY = ModelFamily(name, config, trainer, sampler)`, and
one line in `FAMILIES` below; `gpn-hil train --model`, the planner and the experiments then
offer it. This module imports no torch: a family's module is loaded when first asked for, so
the command line (which lists the names) starts fast.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gpn_hil.learning.generative.base import ModelFamily, PolicySampler


@dataclass(frozen=True)
class RegisteredFamily:
    """A registry line: where a family lives and what it is, in a phrase for `--help`."""

    module: str
    summary: str


FAMILIES: dict[str, RegisteredFamily] = {
    "gpn": RegisteredFamily(
        "gpn_hil.learning.generative.gpn", "the paper's conditional GAN (Eq. 2)"
    ),
    "flow": RegisteredFamily(
        "gpn_hil.learning.generative.flow", "conditional flow matching over the same policies"
    ),
}


def family(name: str) -> ModelFamily:
    """The registered family called `name` (its module imported on first use).

    Raises:
        CheckpointError: no such family (the message lists the known ones).
    """
    from gpn_hil.learning.generative.base import CheckpointError, ModelFamily

    if name not in FAMILIES:
        raise CheckpointError(f"unknown model family {name!r}; known: {', '.join(FAMILIES)}")
    entry = importlib.import_module(FAMILIES[name].module).FAMILY
    if not isinstance(entry, ModelFamily) or entry.name != name:
        raise TypeError(f"{FAMILIES[name].module}.FAMILY must be ModelFamily({name!r}, ...)")
    return entry


def load_checkpoint(path: str | Path, architecture: dict | None = None) -> tuple[dict, dict]:
    """Read a checkpoint of any registered family: (state, meta), its definition checked.

    Raises:
        CheckpointError: missing, corrupt, another format, an unknown family, or a network
            definition that does not match `architecture` (or this code's).
    """
    from gpn_hil.learning.generative.base import check_definition, read_checkpoint

    state, meta = read_checkpoint(path)
    check_definition(path, meta, family(meta["model"]).config, architecture)
    return state, meta


def load_sampler(
    path: str | Path, project: bool | None = None, sample_steps: int | None = None
) -> PolicySampler:
    """The sampler for whichever family the checkpoint at `path` holds.

    Args:
        project: land every sample on its condition with `LandingProjection`; None: as the
            model was trained (see `PolicySampler`).
        sample_steps: a flow model's integration steps per sample (`FlowSampler`); None: the
            checkpoint's.

    Raises:
        CheckpointError: see `load_checkpoint`.
        ValueError: `sample_steps` for a model that is not a flow, or below 1.
    """
    state, meta = load_checkpoint(path)
    if sample_steps is None:
        return family(meta["model"]).sampler(state, meta, project)
    if meta["model"] != "flow":
        raise ValueError(
            f"{path} holds a {meta['model']} model: sample_steps is for flow models only"
        )
    from gpn_hil.learning.generative.flow import FlowSampler

    return FlowSampler(state, meta, project, sample_steps)


__all__ = ["FAMILIES", "RegisteredFamily", "family", "load_checkpoint", "load_sampler"]
