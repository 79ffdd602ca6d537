"""The campaign's Dask cluster: a local cluster of processes or a running scheduler
(:func:`connect`), the workers' warm-up, and how the client tells a scheduler that went away.
``dask`` is imported only when a campaign has flights to fly."""
from __future__ import annotations

import os
import time

__all__ = ["default_workers", "connect", "warm_up", "warm_worker", "scheduler_gone", "shutdown"]


def default_workers():
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def connect(workers, scheduler, n_flights, allowed_failures, scheduler_timeout, quiet):
    """(client, cluster or None, number of workers)."""
    import logging

    try:
        import dask
        from dask.distributed import Client, LocalCluster
    except ImportError:
        from ..extras import MissingExtraError
        raise MissingExtraError("campaigns", "dask[distributed]", "campaign") from None
    if scheduler:
        from .scheduler import open_client
        client = open_client(scheduler, scheduler_timeout)     # SchedulerError: the reason in words
        return client, None, len(client.scheduler_info().get("workers", {}))
    k = max(1, min(workers or default_workers(), n_flights))
    # worker-saturation 1.0: once the scheduler queues the flights (a campaign of more than
    # two flights per worker, see _fly_all), a worker holds only the flight it flies, so its
    # death charges that flight alone; with the default 1.1 a neighbour would be charged too
    with dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures,
                          "distributed.scheduler.worker-saturation": 1.0}):
        cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR if quiet else logging.WARNING)
    try:
        client = Client(cluster, set_as_default=False)
    except BaseException:
        cluster.close()
        raise
    return client, cluster, k


def warm_up(client, sc, controllers, result):
    """Each worker imports quadmpc and flies a 0.05 s flight of each controller once, so the
    compiled code is loaded before the clock of the throughput starts (``result.warmup_s``)."""
    t0 = time.perf_counter()
    try:
        client.run(warm_worker, sc, tuple(controllers))
    except Exception:  # noqa: BLE001 - a worker that cannot warm up fails its flights, which say why
        pass
    result.warmup_s = time.perf_counter() - t0


def warm_worker(sc, controllers):
    from ..sim import SimConfig
    from ..scenarios import run_scenario
    for c in controllers:
        try:
            run_scenario(sc, c, config=SimConfig(t_final=min(0.05, sc.t_final)))
        except Exception:  # noqa: BLE001 - the real flight reports it
            pass


def scheduler_gone(client, e):
    """Whether ``e`` comes of the client having lost its scheduler: the client cancels every
    future with the reason "scheduler-connection-lost" and leaves the "running" status."""
    return client.status != "running" or getattr(e, "reason", None) == "scheduler-connection-lost"


def shutdown(client, cluster):
    client.close()
    if cluster is not None:
        cluster.close()
