"""Whole loops on loopback, the parts as child processes.

``bridge.sitl.bundled``
    ``vesselguide sitl``: the bundled plant and the bridge, lockstep or realtime.
``bridge.sitl.firmware``
    ``sitl --autopilot ...``: real ArduPilot SITL firmware with its own or our physics.
``bridge.sitl.stock``
    ``sitl --autopilot ardurover --controller autopilot``: the firmware's own navigation
    flies the path as its mission (AUTO), vesselguide only records.
``bridge.sitl.truth``
    a run's rows: the truth (plant CSV or firmware SIM_STATE) merged with the bridge's
    controller states on the vehicle clock.
``bridge.sitl.children``
    the child processes: their command prefix and environment, the one "signal, wait,
    kill" stop, reading their stderr.
``bridge.sitl.calibrate``
    ``vesselguide calibrate``: identify a vehicle's setpoint calibration.
"""
