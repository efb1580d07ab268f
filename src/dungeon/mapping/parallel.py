"""Where fragment and pair work runs: in-process, a process pool (default) or Dask distributed."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Iterator, Sequence


class Runner:
    """Runs ``fn(*args)`` for many argument tuples; results come back in input order."""

    kind = "serial"

    def map(self, fn: Callable, args: Sequence[tuple], progress: Callable[[int], None] | None = None) -> list:
        """``[fn(*a) for a in args]``, possibly in parallel."""
        out = []
        for a in args:
            out.append(fn(*a))
            if progress:
                progress(1)
        return out

    def close(self) -> None:
        """Release workers."""

    def __enter__(self) -> "Runner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class PoolRunner(Runner):
    """A ``spawn`` process pool (Open3D is not fork-safe), kept alive across stages."""

    kind = "process-pool"

    def __init__(self, workers: int) -> None:
        import multiprocessing as mp

        self.workers = workers
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))

    def map(self, fn: Callable, args: Sequence[tuple], progress: Callable[[int], None] | None = None) -> list:
        futs = {self._pool.submit(fn, *a): k for k, a in enumerate(args)}
        out: list = [None] * len(args)
        for f in as_completed(futs):
            out[futs[f]] = f.result()
            if progress:
                progress(1)
        return out

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskRunner(Runner):
    """Dask distributed: a scheduler address (``tcp://host:8786``) or an existing Client/cluster."""

    kind = "dask"

    def __init__(self, scheduler: Any) -> None:
        from distributed import Client

        self._own = isinstance(scheduler, str)
        if isinstance(scheduler, Client):
            self.client = scheduler
        elif isinstance(scheduler, str):
            self.client = Client(scheduler)
        else:  # a cluster object such as LocalCluster
            self.client = Client(scheduler)
            self._own = True

    def map(self, fn: Callable, args: Sequence[tuple], progress: Callable[[int], None] | None = None) -> list:
        from distributed import as_completed as dask_completed

        futs = [self.client.submit(fn, *a, pure=False) for a in args]
        index = {f.key: k for k, f in enumerate(futs)}
        out: list = [None] * len(args)
        for f in dask_completed(futs):
            out[index[f.key]] = f.result()
            if progress:
                progress(1)
        return out

    def close(self) -> None:
        if self._own:
            self.client.close()


def default_workers() -> int:
    """Workers for the process pool: the CPU count ($DUNGEON_WORKERS overrides)."""
    env = os.environ.get("DUNGEON_WORKERS")
    if env:
        return max(1, int(env))
    return max(1, os.cpu_count() or 1)


def make_runner(workers: int | None = None, scheduler: Any = None) -> Runner:
    """Dask when given a scheduler, else a process pool (in-process for one worker)."""
    if scheduler is not None:
        return DaskRunner(scheduler)
    n = default_workers() if workers is None else workers
    return Runner() if n <= 1 else PoolRunner(n)


def chunks(seq: Sequence, n: int) -> Iterator[Sequence]:
    """Consecutive slices of at most ``n`` items."""
    for i in range(0, len(seq), n):
        yield seq[i:i + n]
