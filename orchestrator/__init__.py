"""fmpy-based co-simulation orchestrator and the ``tedhr`` command line."""
