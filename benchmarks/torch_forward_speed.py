"""Torch forward-model throughput next to the numpy model's, in one run (policies/s and ratio).

Machines differ 2–3× in speed, so the number to compare across machines is the ratio
torch / numpy at the same batch: below 1 the torch model is slower than numpy's.

    python benchmarks/torch_forward_speed.py [--batches 64 1000 100000] [--seconds 1.0]
        [--dtype float32] [--device cpu] [--threads N]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch

from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import sample_valid_policies
from gpn_hil.throw.torch_model import TorchForwardModel


def policies_per_second(run: Callable[[], object], batch: int, seconds: float, sync) -> float:
    """Median over repeats filling about `seconds` (at least 5), after two warm-up calls."""
    for _ in range(2):
        run()
    sync()
    times: list[float] = []
    deadline = time.perf_counter() + seconds
    while len(times) < 5 or time.perf_counter() < deadline:
        start = time.perf_counter()
        run()
        sync()
        times.append(time.perf_counter() - start)
    return batch / float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 1000, 100_000])
    parser.add_argument("--seconds", type=float, default=1.0, help="timing per measurement")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    model = BaxterModel()
    forward = ForwardModel(model)
    torch_model = TorchForwardModel(model, dtype=dtype, device=args.device)
    device = torch_model.device

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    all_policies = sample_valid_policies(max(args.batches), model, np.random.default_rng(0))
    print(
        f"torch {torch.__version__}, {args.dtype} on {device}, "
        f"{torch.get_num_threads()} CPU threads; numpy predict(validate=False) in float64"
    )
    for batch in args.batches:
        policies = all_policies[:batch]
        tensor = torch.as_tensor(policies, dtype=dtype, device=device)
        leaf = tensor.clone().requires_grad_()

        def numpy_forward(policies: np.ndarray = policies) -> object:
            return forward.predict(policies, validate=False)

        def torch_forward(tensor: torch.Tensor = tensor) -> object:
            with torch.no_grad():
                return torch_model.landing(tensor)

        def torch_backward(leaf: torch.Tensor = leaf) -> object:
            leaf.grad = None
            landing, flight = torch_model.landing(leaf)
            (landing.square().sum() + flight.sum()).backward()
            return leaf.grad

        numpy_rate = policies_per_second(numpy_forward, batch, args.seconds, lambda: None)
        forward_rate = policies_per_second(torch_forward, batch, args.seconds, sync)
        backward_rate = policies_per_second(torch_backward, batch, args.seconds, sync)
        print(
            f"batch {batch:>7,}: numpy forward {numpy_rate:>12,.0f} policies/s | torch forward "
            f"{forward_rate:>12,.0f} ({forward_rate / numpy_rate:.2f}x numpy) | torch "
            f"forward+backward {backward_rate:>12,.0f} ({backward_rate / numpy_rate:.2f}x numpy)"
        )


if __name__ == "__main__":
    main()
