"""The Dask client of a study: a LocalCluster on this machine, or an existing scheduler."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from canhil.errors import InputError, TransportError

CONNECT_TIMEOUT_S = 5
# What a LocalCluster's servers do in the background costs CPU for every second the study runs, on the cores the
# points need: by default about 0.09 core-seconds per second (a profiler sampling the task thread every 10 ms, a
# blocked-event-loop watchdog every 20 ms, a memory monitor every 100 ms, the dashboard). Quieted, about 0.02.
QUIET = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
         "distributed.worker.memory.monitor-interval": "1s"}


@contextmanager
def client_for(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A connected client: to ``scheduler`` (its workers need canhil installed), else a LocalCluster of
    ``workers`` single-threaded worker processes on the loopback interface."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except ValueError as exc:
            raise InputError(f"--scheduler {scheduler!r}: not a scheduler address ({exc})") from None
        except (OSError, TimeoutError) as exc:
            raise TransportError(f"cannot reach the Dask scheduler at {scheduler}: "
                                 f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        with client:
            yield client
        return
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    with dask.config.set(QUIET):  # read by the scheduler and handed to each worker process when they start
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
        with cluster, Client(cluster) as client:
            yield client
