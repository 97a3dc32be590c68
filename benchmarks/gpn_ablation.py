"""Which GPN training makes the adversarial game informative: an ablation, by measurement.

Trains each variant of `gpn_hil.learning.generative.gpn.GPNConfig` on the shipped repertoire
for the same number of epochs and seed, and prints, per variant, the forward model's landing
RMSE and flight diversity on 25 training targets × 10 samples (`PolicyModelTrainer.evaluate`),
the discriminator's last loss (BCE at chance is ln 2 = 0.693) and the time per epoch:

    python benchmarks/gpn_ablation.py --epochs 100 [--out docs/gpn_ablation.json]

The variants: the paper's schedule (Eq. 2, 20 generator steps per discriminator step); the
physics term ‖f(G(z, c)) − c‖ through the differentiable forward model; with a 1:1 update
ratio; with the hinge loss and spectral normalisation in the discriminator.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from gpn_hil import shipped
from gpn_hil.files import write_json
from gpn_hil.learning.generative.gpn import GPNConfig, GPNTrainer
from gpn_hil.robot.baxter import BaxterModel

VARIANTS: dict[str, dict] = {
    "paper (Eq. 2, 20:1)": {},
    "+ physics": {"physics_weight": 1.0},
    "+ physics, 1:1": {"physics_weight": 1.0, "generator_steps": 1},
    "+ physics, 1:1, hinge + SN": {
        "physics_weight": 1.0,
        "generator_steps": 1,
        "adversarial_loss": "hinge",
        "spectral_norm": True,
    },
    "+ physics ×5, 1:1, hinge + SN": {
        "physics_weight": 5.0,
        "generator_steps": 1,
        "adversarial_loss": "hinge",
        "spectral_norm": True,
    },
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=100, help="epochs per variant (100)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument("--out", help="also write the table as JSON here")
    args = parser.parse_args()
    with np.load(shipped.REPERTOIRE) as data:
        policies, landing = data["policies"], data["landing"]
    landed = np.isfinite(landing).all(axis=1)
    policies, landing = policies[landed], landing[landed]
    model = BaxterModel()
    rows = []
    print(
        f"{len(policies)} episodes, {args.epochs} epochs each, seed {args.seed}, torch threads "
        f"{torch.get_num_threads()}"
    )
    print(f"{'variant':<32} {'RMSE (m)':>9} {'diversity (m)':>14} {'D loss':>7} {'s/epoch':>8}")
    for name in args.variants:
        config = GPNConfig(epochs=args.epochs, seed=args.seed, **VARIANTS[name])
        trainer = GPNTrainer(policies, landing, config, model)
        start = time.perf_counter()
        trainer.train(progress=False, evaluate_every=args.epochs)
        per_epoch = (time.perf_counter() - start) / args.epochs
        last = trainer.history[-1]
        row = {"variant": name, "settings": VARIANTS[name], "seconds_per_epoch": per_epoch, **last}
        rows.append(row)
        print(
            f"{name:<32} {last['eval_rmse_m']:>9.3f} {last['eval_diversity_m']:>14.3f} "
            f"{last['d_loss']:>7.3f} {per_epoch:>8.2f}",
            flush=True,
        )
    if args.out:
        command = f"python benchmarks/gpn_ablation.py --epochs {args.epochs} --seed {args.seed}"
        record = {"command": command, "rows": rows}
        write_json(Path(args.out), record)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
