"""The Dask worker plugins of campaigns (imported only where Dask runs)."""

from __future__ import annotations

from distributed import WorkerPlugin


class FreeFmusAtClose(WorkerPlugin):
    """Frees the worker's FMU instances (and deletes the folders they were extracted to) when the
    worker closes: worker processes end with os._exit, where no atexit handler runs."""

    name = "tedhr-free-fmus"

    def teardown(self, worker) -> None:
        from .host.cache import close_all
        close_all()


class WarmStart(WorkerPlugin):
    """Loads, when a worker starts (or joins later), what its flights run: each controller's compiled
    kernels and, through the FMUs, its FMU system (:func:`.worker.warm_up`). Registered before any
    task is submitted, so a worker's first flight costs what a later one does."""

    name = "tedhr-warm-start"

    def __init__(self, backend: str, flights: list, fmu_dir: str | None = None, own_workers: bool = False) -> None:
        self.backend, self.flights, self.fmu_dir = backend, flights, fmu_dir
        self.own_workers = own_workers  # the embedded cluster's: they run nothing but the campaign's flights

    def setup(self, worker) -> None:
        from .worker import numba_without_blas, warm_up
        if self.own_workers:
            numba_without_blas()
        try:
            warm_up(self.backend, self.flights, self.fmu_dir)
        except Exception:  # noqa: BLE001 - the flights themselves then fail with the campaign's own message
            pass
