"""The Dask worker plugin of campaigns (imported only where Dask runs)."""

from __future__ import annotations

from distributed import WorkerPlugin


class FreeFmusAtClose(WorkerPlugin):
    """Frees the worker's FMU instances (and deletes the folders they were extracted to) when the
    worker closes: worker processes end with os._exit, where no atexit handler runs."""

    name = "tedhr-free-fmus"

    def teardown(self, worker) -> None:
        from .host.cache import close_all
        close_all()
