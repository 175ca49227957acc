"""FMI 2.0 co-simulation FMUs of the TedHR suite (pythonfmu slaves), docs/design.md §9.

Thin adapters over :mod:`tedhr_fmu`: each slave builds core objects from its parameters
at exitInitializationMode and calls them in doStep; no equation lives here.

- :mod:`tedhr_fmu.fmus.units`   variable names, units and UnitDefinitions (shared by slaves and build)
- :mod:`tedhr_fmu.fmus.stamp`   content hash of the carried packages (version-mismatch detection)
- :mod:`tedhr_fmu.fmus._base`   the common slave base: the FMI state machine and error handling
- :mod:`tedhr_fmu.fmus._variables`, :mod:`tedhr_fmu.fmus._state`, :mod:`tedhr_fmu.fmus.start_values`, :mod:`tedhr_fmu.fmus.errors`   its variables, FMU state, start values and error
- :mod:`tedhr_fmu.fmus.slaves`  TedhrPlant, TedhrWind, TedhrReference, TedhrSensors, TedhrFC, TedhrHC
- :mod:`tedhr_fmu.fmus.build`   ``tedhr build-fmus``: pythonfmu build + modelDescription post-processing
"""
