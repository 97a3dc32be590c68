"""Generative model speed: sampling 1,000 policies (target ≤ 5 ms) and training time per epoch.

For each family (the paper's GPN, conditional flow matching) with its default network, on the
shipped repertoire. The full schedule's time is the measured seconds per epoch times 1,000 epochs,
printed as such (target ≤ 15 min). Sampling 64, the planner's candidate count, is printed too.

    python benchmarks/gpn_speed.py [--epochs 5] [--model gpn flow]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from gpn_hil import shipped
from gpn_hil.learning.generative import FAMILIES, family, load_sampler
from gpn_hil.robot.baxter import BaxterModel


def median_ms(function, repeats: int = 50) -> float:
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--model", nargs="+", choices=sorted(FAMILIES), default=["gpn", "flow"])
    args = parser.parse_args()
    with np.load(shipped.REPERTOIRE) as data:
        policies, landing = data["policies"], data["landing"]
    condition = np.median(landing, axis=0)
    for name in args.model:
        chosen = family(name)
        config = chosen.config()
        trainer = chosen.trainer(policies, landing, config, BaxterModel())
        start = time.perf_counter()
        trainer.train(epochs=args.epochs, progress=False)
        per_epoch = (time.perf_counter() - start) / args.epochs
        with tempfile.TemporaryDirectory() as folder:
            sampler = load_sampler(trainer.save(Path(folder) / "model.pt"))
        # With the expected landings, as `Samples.landing` gives them on first use (a refining
        # planner never asks for them): the figures in docs/measurements.md include them.
        thousand = median_ms(lambda s=sampler: s.sample(condition, 1000).landing)
        planner = median_ms(lambda s=sampler: s.sample(condition, 64).landing)
        print(
            f"{name}: sampling 1,000 policies: median {thousand:.2f} ms over 50 runs; target 5 ms "
            f"-> ratio {thousand / 5:.2f}x the target; 64 policies: {planner:.2f} ms"
        )
        print(
            f"{name}: training {per_epoch:.2f} s per epoch ({len(policies)} episodes, batch "
            f"{config.batch_size}) -> 1,000 epochs ≈ {per_epoch * 1000 / 60:.1f} min (estimate "
            f"from {args.epochs} epochs); target 15 min"
        )


if __name__ == "__main__":
    main()
