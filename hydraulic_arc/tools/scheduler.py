"""Where ``tune`` and ``montecarlo`` run their tasks: Dask in-process, a Dask cluster, or no Dask.

``--scheduler`` takes ``none`` (the tasks run one after another in this process, no Dask),
an address (``tcp://HOST:8786``: an existing ``dask scheduler`` with its workers), or, by
default, nothing: an in-process ``LocalCluster`` with one worker thread, whose numba kernel
uses every core. A task is a plain function of plain data, so any worker anywhere runs it.
"""

from __future__ import annotations

from typing import Any

from hydraulic_arc.core.errors import ConfigError


class DaskClient:
    """A Dask client for ``scheduler`` (see the module), or none; close it after use.

    :param scheduler: None (in-process LocalCluster), ``none`` (no Dask) or an address.
    :raises hydraulic_arc.core.errors.ConfigError: distributed missing, or the scheduler
        not reachable.
    """

    def __init__(self, scheduler: str | None) -> None:
        self.client: Any = None
        self.cluster: Any = None
        if scheduler == 'none':
            return
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError("dask distributed is not installed: pip install "
                              "'hydraulic_arc[tools]', or use --scheduler none") from None
        if scheduler is None:
            # In-process: one worker thread, whose numba kernel uses every core. The
            # dashboard on a free port: None does not switch it off (distributed starts it
            # on 8787, and warns when another cluster holds that port).
            self.cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                        dashboard_address=':0')
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(scheduler, timeout=5)
            except (OSError, TimeoutError, ValueError) as err:
                raise ConfigError(f'cannot reach the Dask scheduler {scheduler}: '
                                  f"{' '.join(str(err).split())}") from None

    def close(self) -> None:
        """Close the client and the in-process cluster, if any."""
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
