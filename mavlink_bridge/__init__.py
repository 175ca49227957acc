"""MAVLink 2 bridge exposing a TedHR controller as PX4-like flight software over UDP.

``tedhr_fmu.mavlink_bridge.bridge.Bridge`` (sitl and hil modes), ``tedhr_fmu.orchestrator.host.hil_client.HilController``
(drive a hil bridge from an orchestrator as if it were a controller), ``tedhr_fmu.mavlink_bridge.cli``
(``tedhr bridge`` / ``python -m tedhr_fmu.mavlink_bridge``). See mavlink_bridge/README.md.
"""
