"""tedhr_fmu: physics and control core of the TedHR co-simulation suite.

Everything here is plain numpy/scipy and knows nothing of FMI, MAVLink or Dask;
the FMUs, the orchestrator and the MAVLink bridge are thin adapters over it.
"""

__version__ = "0.1.0"
