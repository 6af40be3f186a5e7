"""The Dask cluster a sweep runs on: an existing scheduler (``--scheduler``, its address checked, the connection
bounded in time) or a :class:`dask.distributed.LocalCluster` of worker processes, closed in order at the end
(the client, then the cluster) so a clean sweep prints nothing after its result."""

from __future__ import annotations

import contextlib
import logging
import os
import sys

from piezobench import defaults as D
from piezobench.errors import UsageError, one_line

__all__ = ["client", "scheduler_address"]


def scheduler_address(text: str) -> str:
    """``--scheduler``: a Dask scheduler's address ``tcp://HOST:PORT`` (or ``tls://``), checked before anything runs.

    Raises
    ------
    UsageError
        For anything else (a bare word, a missing or non-numeric port, a port outside 1-65535).
    """
    scheme, sep, rest = text.partition("://")
    host, colon, port = rest.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host  # [IPv6]
    if not (sep and scheme in ("tcp", "tls") and colon and host and port.isdigit() and 1 <= int(port) <= 65535
            and not any(c.isspace() or c in "/@" for c in host)):
        raise UsageError(f"piezobench sweep: --scheduler: found {text!r}, expected an address tcp://HOST:PORT "
                         "(or tls://HOST:PORT) of a running Dask scheduler")
    return text


def _warn_close(what: str, exc: BaseException) -> None:
    print(f"piezobench sweep: warning: {what} did not close within {D.DASK_CLOSE_TIMEOUT_S:g} s "
          f"({type(exc).__name__}); the results are complete", file=sys.stderr)


@contextlib.contextmanager
def client(workers: int | None, scheduler: str | None, tasks: int):
    """A Dask client: on the cluster at ``scheduler``, else on a new LocalCluster of ``workers`` processes (at
    most one per task). On leaving, the client is closed first, then the cluster it ran on (each within
    :data:`~piezobench.defaults.DASK_CLOSE_TIMEOUT_S`), so no worker outlives its scheduler to log errors."""
    from dask.distributed import Client, LocalCluster
    cluster = None
    if scheduler is not None:
        try:
            dask_client = Client(scheduler_address(scheduler), timeout=f"{D.DASK_CONNECT_TIMEOUT_S}s")
        except UsageError:
            raise
        except Exception as exc:  # noqa: BLE001 - OSError on a timeout; a server that is no scheduler: anything
            raise UsageError(f"piezobench sweep: --scheduler: cannot connect to {scheduler} within "
                             f"{D.DASK_CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}: {one_line(exc)[:120]})") from None
    else:
        cluster = LocalCluster(n_workers=min(workers or os.cpu_count() or 1, tasks), threads_per_worker=1,
                               processes=True, dashboard_address=":0", silence_logs=logging.ERROR)
        dask_client = Client(cluster)
    try:
        yield dask_client
    finally:
        try:
            dask_client.close(timeout=D.DASK_CLOSE_TIMEOUT_S)
        except (TimeoutError, OSError) as exc:
            _warn_close("the Dask client", exc)
        if cluster is not None:
            try:
                cluster.close(timeout=D.DASK_CLOSE_TIMEOUT_S)
            except (TimeoutError, OSError) as exc:
                _warn_close("the local Dask cluster", exc)
