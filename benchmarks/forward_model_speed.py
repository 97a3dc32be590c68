"""Forward-model throughput: policies/s for FK + Jacobian + ballistic landing, batched (numpy).

Target: ≥ 100,000 policies/s on the 2-core CI machine.

    python benchmarks/forward_model_speed.py [--batch 100000] [--repeats 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import sample_valid_policies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    model = BaxterModel()
    forward = ForwardModel(model)
    policies = sample_valid_policies(args.batch, model, np.random.default_rng(0))
    forward.predict(policies[:1000])  # warm-up
    for validate in (False, True):
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            forward.predict(policies, validate=validate)
            times.append(time.perf_counter() - start)
        best, median = min(times), float(np.median(times))
        print(
            f"forward model, batch {args.batch}, validate={validate}: median {median * 1e3:.1f} ms"
            f" -> {args.batch / median:,.0f} policies/s (best {args.batch / best:,.0f}); "
            f"target 100,000 -> ratio {args.batch / median / 1e5:.1f}x"
        )


if __name__ == "__main__":
    main()
