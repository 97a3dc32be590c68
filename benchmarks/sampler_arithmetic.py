"""What bounds the live planner's sampling: the flow network's arithmetic, or torch's overhead.

Times, on one thread as the planner daemon runs (`torch.set_num_threads(1)`), for the planner's
64 candidates and its `LIVE_FLOW_STEPS` midpoint steps: the live sampler's `sample` (the
velocity field's evaluations, the landing predictions, the unit conversions), the integration
alone under `no_grad` and under `inference_mode`, and one evaluation of the field, with the
multiply-adds that evaluation does and the rate that makes. A rate near what one core can do
(tens of GFLOP/s with AVX2) means only less arithmetic makes sampling faster.

    python benchmarks/sampler_arithmetic.py [--repeats 200] [--model gpn_hil/data/flow.pt]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from gpn_speed import median_ms  # this folder's
from torch import nn

from gpn_hil import shipped
from gpn_hil.hil.planner_daemon import load_live_sampler
from gpn_hil.learning.generative.flow import FlowSampler, integrate

CANDIDATES = 64  # the planner's pool


def multiply_adds(network: nn.Module, rows: int) -> int:
    """Multiply-adds of one evaluation of `network`'s linear layers on `rows` rows."""
    layers = [m for m in network.modules() if isinstance(m, nn.Linear)]
    return rows * sum(layer.in_features * layer.out_features for layer in layers)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200, help="timed calls each (200)")
    parser.add_argument("--model", default=str(shipped.FLOW), help="a flow checkpoint")
    args = parser.parse_args()
    torch.set_num_threads(1)
    sampler = load_live_sampler(args.model)
    if not isinstance(sampler, FlowSampler):
        raise SystemExit(f"{args.model} is not a flow checkpoint")
    field = sampler.field
    target = np.array([[1.0, -0.8]])
    unit_conditions = torch.zeros(CANDIDATES, 2)
    x, t = torch.randn(CANDIDATES, 15), torch.zeros(CANDIDATES)
    steps = sampler.sample_steps
    whole = median_ms(lambda: sampler.sample(target, CANDIDATES, seed=1), args.repeats)
    with torch.no_grad():
        plain = median_ms(lambda: integrate(field, unit_conditions, steps, None), args.repeats)
        one = median_ms(lambda: field(x, t, unit_conditions), args.repeats)
    with torch.inference_mode():
        inference = median_ms(lambda: integrate(field, unit_conditions, steps, None), args.repeats)
    macs = multiply_adds(field, CANDIDATES)
    print(
        f"{CANDIDATES} candidates, {steps} midpoint steps ({2 * steps} evaluations), one thread; "
        f"medians of {args.repeats} calls"
    )
    print(f"  sampler.sample: {whole:.2f} ms")
    print(f"  integration: {plain:.2f} ms under no_grad, {inference:.2f} ms under inference_mode")
    print(
        f"  one evaluation: {one:.3f} ms, {macs / 1e6:.1f} million multiply-adds, "
        f"{2 * macs / (one * 1e-3) / 1e9:.0f} GFLOP/s; {2 * steps} of them: "
        f"{2 * steps * one:.2f} ms"
    )


if __name__ == "__main__":
    main()
