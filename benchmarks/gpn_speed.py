"""GPN speed: sampling 1,000 policies (target ≤ 5 ms) and training time per epoch.

The default (paper) network on the shipped repertoire. The full schedule's time is the measured
seconds per epoch times 1,000 epochs, printed as such (target ≤ 15 min).

    python benchmarks/gpn_speed.py [--epochs 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from gpn_hil.baxter import BaxterModel
from gpn_hil.cli import SHIPPED_REPERTOIRE
from gpn_hil.gpn import GPNConfig, GPNSampler, GPNTrainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=5)
    args = parser.parse_args()
    with np.load(SHIPPED_REPERTOIRE) as data:
        policies, landing = data["policies"], data["landing"]
    trainer = GPNTrainer(policies, landing, GPNConfig(), BaxterModel())
    start = time.perf_counter()
    trainer.train(epochs=args.epochs, progress=False)
    per_epoch = (time.perf_counter() - start) / args.epochs
    with tempfile.TemporaryDirectory() as folder:
        sampler = GPNSampler(trainer.save(Path(folder) / "gpn.pt"))
    condition = np.median(landing, axis=0)
    sampler.sample(condition, 1000)
    times = []
    for _ in range(50):
        start = time.perf_counter()
        sampler.sample(condition, 1000)
        times.append(time.perf_counter() - start)
    median = float(np.median(times)) * 1e3
    print(
        f"sampling 1,000 policies: median {median:.2f} ms over 50 runs; target 5 ms -> "
        f"ratio {median / 5:.2f}x the target"
    )
    print(
        f"training: {per_epoch:.2f} s per epoch ({len(policies)} episodes, batch 250, "
        f"{len(policies) // 250} generator updates) -> 1,000 epochs ≈ "
        f"{per_epoch * 1000 / 60:.1f} min (estimate from {args.epochs} epochs); target 15 min"
    )


if __name__ == "__main__":
    main()
