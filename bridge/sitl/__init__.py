"""Whole loops on loopback, the parts as child processes.

``bridge.sitl.bundled``
    ``vesselguide sitl``: the bundled plant and the bridge, lockstep or realtime.
``bridge.sitl.firmware``
    ``sitl --autopilot ...``: real ArduPilot SITL firmware with its own or our physics.
``bridge.sitl.calibrate``
    ``vesselguide calibrate``: identify a vehicle's setpoint calibration.
"""
