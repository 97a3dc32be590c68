"""The local engine: spawned worker processes on this machine (`concurrent.futures`).

A `ProcessPoolExecutor`, not `multiprocessing.Pool`: when a worker dies (killed, out of
memory, a crash in pybullet) the pool breaks and `map` raises at once, where `Pool` would
replace the worker, lose its task and wait for it forever.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from gpn_hil.compute.engine import Engine, EngineError, Result, Task
from gpn_hil.orphans import exit_with_parent


def _lost(exc: BrokenProcessPool) -> EngineError:
    return EngineError(
        f"a local worker process died ({exc}); finished work is kept: rerun the same command "
        "to resume"
    )


class LocalEngine(Engine):
    """`workers` spawned processes on this machine (see `Engine`); `address` must be None."""

    def __init__(
        self,
        workers: int,
        setup: Callable[..., None] | None,
        setup_args: tuple[Any, ...],
        address: str | None = None,
        gpus_per_worker: float = 0.0,
    ) -> None:
        super().__init__(workers, setup, setup_args, address, gpus_per_worker)
        if address is not None or gpus_per_worker:
            raise EngineError(
                "the local engine runs on this machine as it is; it takes no address and "
                "reserves no GPUs"
            )
        # spawn, not fork: pybullet and torch do not survive a fork of a process using them.
        # Each worker exits when this process is gone, killed or not (gpn_hil.orphans).
        self._pool = ProcessPoolExecutor(
            workers,
            mp_context=mp.get_context("spawn"),
            initializer=exit_with_parent,
            initargs=(os.getpid(), setup, setup_args),
        )

    def map(
        self, function: Callable[[Task], Result], tasks: Iterable[Task], chunksize: int = 1
    ) -> Iterator[Result]:
        try:
            yield from self._pool.map(function, tasks, chunksize=chunksize)
        except BrokenProcessPool as exc:
            raise _lost(exc) from exc

    def map_unordered(
        self, function: Callable[[Task], Result], tasks: Iterable[Task]
    ) -> Iterator[tuple[int, Result]]:
        futures = {self._pool.submit(function, task): index for index, task in enumerate(tasks)}
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        except BrokenProcessPool as exc:
            raise _lost(exc) from exc
        finally:
            for future in futures:
                future.cancel()

    def describe(self) -> str:
        return f"{self.workers} local processes"

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
