"""The FMI host layer: load, instantiate, step and reset the FMUs, the stages and sides over them,
:class:`~tedhr_fmu.orchestrator.host.system.FmuSystem`, and a controller over MAVLink in place of the
controller FMU (the HIL client). The orchestrator (CLI, campaigns, sweeps) and the MAVLink bridge
both use it; it imports neither.

- :mod:`.builds`       the built FMUs: where, whether fit to use, rebuild under a file lock
- :mod:`.unzip`        extraction folders per process, and the sweep of dead processes' folders
- :mod:`.fmu`          one FMU instance through fmpy (:class:`~.fmu.Fmu`)
- :mod:`.program`      stages: a plant interval or a control instant as one call (C kernel or Python)
- :mod:`.sides`        the plant side and the control side over the FMUs
- :mod:`.system`       :class:`~.system.FmuSystem`, the closed loop for one controller
- :mod:`.cache`        the process's systems between flights (:func:`~.cache.fly_fmus`), freed at exit
- :mod:`.hil_client`   a ``tedhr bridge --mode hil`` as the controller (lockstep over MAVLink)
- :mod:`.wire`, :mod:`.frames`, :mod:`.table_decoder`   the MAVLink the lockstep needs
"""
