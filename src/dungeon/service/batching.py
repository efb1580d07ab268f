"""Dynamic micro-batching: concurrent locate requests share one batched localizer call.

Each request queues its scan and awaits a future; the first one schedules a flush with
``loop.call_soon``, so every request that is already runnable in the same event-loop turn joins
the batch. An idle server answers a lone request at once (batch of one, no added wait). Each scan
of a batch goes through the localizer's single-query path (``one``): for request-sized batches it
is cheaper per scan than the matrix-product batch path (measured: ~90 vs ~290 us per scan for the
best configuration on Equad-01 under load), and gives the same answers; ``many`` is kept for callers
that want the batch path.
"""

from __future__ import annotations

import asyncio
from typing import Any, Callable, Mapping, Sequence

from dungeon.localize.base import Estimate


class MicroBatcher:
    """Batches ``predict_one`` calls made from one event loop."""

    def __init__(self, one: Callable[[Mapping[str, float]], Estimate],
                 many: Callable[[Sequence[Mapping[str, float]]], list[Estimate]], max_batch: int = 64) -> None:
        self.one, self.many, self.max_batch = one, many, max_batch
        self._queue: list[tuple[Mapping[str, float], asyncio.Future]] = []
        self._scheduled = False
        self.batches = 0
        self.scans = 0

    async def locate(self, scan: Mapping[str, float]) -> Estimate:
        """The estimate for ``scan`` (computed together with concurrent requests)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()
        self._queue.append((scan, fut))
        if not self._scheduled:
            self._scheduled = True
            loop.call_soon(self._flush, loop)
        return await fut

    def _flush(self, loop: asyncio.AbstractEventLoop) -> None:
        batch, self._queue = self._queue[: self.max_batch], self._queue[self.max_batch:]
        if self._queue:
            loop.call_soon(self._flush, loop)
        else:
            self._scheduled = False
        live = [(s, f) for s, f in batch if not f.done()]
        if not live:
            return
        self.batches += 1
        self.scans += len(live)
        try:
            # the single-query path costs less per scan than the batch path for the small batches
            # a server sees (tens of scans: the batch path's setup and per-Estimate packing dominate)
            one = self.one
            ests: list[Any] = [one(s) for s, _ in live]
        except Exception as exc:  # noqa: BLE001 - handed to every waiting request
            for _, f in live:
                if not f.done():
                    f.set_exception(exc)
            return
        for (_, f), e in zip(live, ests):
            if not f.done():
                f.set_result(e)
