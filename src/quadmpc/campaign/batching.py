"""Streaming a campaign's flights through the cluster: the flights still to fly are drawn from
the store in chunks, grouped into batches of a few tenths of a second (:class:`Batcher`) and sent
in a bounded window of :data:`WINDOW_PER_WORKER` batches per worker (:func:`fly_all`), so the
client's memory does not grow with the number of flights (docs/design/campaigns.md "Campaigns that stream").
"""
from __future__ import annotations

import math
import time
import uuid

from .cluster import scheduler_gone
from .flight import fly_batch

__all__ = ["Batcher", "fly_all", "WINDOW_PER_WORKER", "MIN_WINDOW", "TASK_SECONDS", "MAX_BATCH", "LOST_KEPT"]

WINDOW_PER_WORKER = 4
"""Batches in flight per worker (at least :data:`MIN_WINDOW` in all): enough that a worker
never waits for the client, few enough that the client holds a bounded number of futures."""
MIN_WINDOW = 8
TASK_SECONDS = 0.5
"""Target duration of one batch (s): the flights of a batch are sent as one Dask task, so the
scheduler's and the store's cost per task (about 5 ms of client CPU and one commit) is
shared by the flights of a batch."""
MAX_BATCH = 64
LOST_KEPT = 1000
"""At most this many lost flights are listed (all are counted)."""
class Batcher:
    """Groups the pending flights into batches: single flights first (to measure them and to
    retry the flights of a batch that killed its workers), then batches sized so that one
    takes about TASK_SECONDS, from the flights' measured wall times."""

    def __init__(self, pending, fixed):
        self.pending, self.fixed = pending, fixed
        self.retry = []
        self.flight_s, self.n_measured = 0.0, 0
        self.exhausted = False

    def size(self):
        if self.fixed:
            return self.fixed
        if self.n_measured < 4:
            return 1
        return max(1, min(MAX_BATCH, int(TASK_SECONDS / max(self.flight_s, 1e-4))))

    def measured(self, rows):
        for r in rows:
            w = r.get("wall_s")
            if w is not None and math.isfinite(w):
                self.n_measured += 1
                self.flight_s += (w - self.flight_s) / min(self.n_measured, 50)   # a running mean

    def next(self):
        """The next batch (a list of (controller, seed)), or None when nothing is left."""
        if self.retry:
            return [self.retry.pop()]
        out = []
        if not self.exhausted:
            n = self.size()
            for pair in self.pending:
                out.append(pair)
                if len(out) == n:
                    break
            else:
                self.exhausted = True
        return out or None


def fly_all(client, flight, sc, pending, total, store, progress, result, options, *, batch=None, window=None):
    """Fly the pending pairs in a bounded window of batches; store each batch's rows as they
    arrive (one transaction). A batch whose worker died ``allowed_failures`` + 1 times is split
    and its flights retried one by one, so only a flight that kills its workers by itself is lost."""
    from dask.distributed import as_completed
    tag = uuid.uuid4().hex[:8]
    if progress:
        progress(0, total, 0)
    t0 = time.perf_counter()
    batcher = Batcher(pending, batch)
    inflight = {}
    ac = as_completed(loop=client.loop)
    counter = [0]

    def width():
        if window:
            return window
        n = len(client.scheduler_info().get("workers", {})) or 1
        return max(MIN_WINDOW, WINDOW_PER_WORKER * n)

    def refill():
        # the batches to send go in one client.map: the scheduler sees them as one group of more
        # than two tasks per thread and queues them (a worker then holds only the batch it flies,
        # so its death charges that batch alone), from the first window on
        w, new = width(), []
        while len(inflight) + len(new) < w:
            pairs = batcher.next()
            if pairs is None:
                break
            new.append(pairs)
        if not new:
            return
        keys = []
        for pairs in new:
            counter[0] += 1
            c0, s0 = pairs[0]
            keys.append(f"quadmpc-fly-{sc.name}-{c0}-{s0}" + (f"+{len(pairs) - 1}" if len(pairs) > 1 else "")
                        + f"-{tag}-{counter[0]}")
        futs = client.map(fly_batch, [flight] * len(new), [sc] * len(new), new, [options] * len(new), pure=False,
                          key=keys)
        for fut, pairs in zip(futs, new):
            inflight[fut] = pairs
            ac.add(fut)

    done = failed = 0
    try:
        refill()
        for fut in ac:
            pairs = inflight.pop(fut)
            try:
                rows = fut.result()
            except Exception as e:  # KilledWorker after allowed_failures, or a flight function that raised
                if scheduler_gone(client, e):
                    inflight.clear()   # cancelled by the client itself; a scheduler that is gone cancels nothing
                    raise
                if len(pairs) > 1:     # retry each flight on its own: only the culprit is lost
                    batcher.retry.extend(reversed(pairs))
                else:
                    first = str(e).splitlines()[0] if str(e) else ""
                    result.n_lost += 1
                    if len(result.lost) < LOST_KEPT:
                        c, s = pairs[0]
                        result.lost.append((c, s, f"{type(e).__name__}: {first}" if first else type(e).__name__))
                    done += 1
            else:
                for (c, s), row in zip(pairs, rows):
                    if (row.get("controller"), row.get("seed"), row.get("scenario")) != (c, s, sc.name):
                        raise RuntimeError(f"flight {c} seed {s} returned the row of "
                                           f"{row.get('controller')} seed {row.get('seed')}")
                if len(rows) != len(pairs):
                    raise RuntimeError(f"a batch of {len(pairs)} flights returned {len(rows)} rows")
                result.duplicates += len(rows) - store.insert_many(rows)
                batcher.measured(rows)
                result.computed += len(rows)
                failed += sum(0 if r["success"] else 1 for r in rows)
                done += len(rows)
            fut.release()
            result.compute_s = time.perf_counter() - t0
            if progress:
                progress(done, total, failed)
            refill()
    finally:  # Ctrl-C or an error: a shared cluster must not go on flying for nobody
        if inflight and client.status == "running":
            client.cancel(list(inflight))
