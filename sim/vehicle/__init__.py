"""The plant's MAVLink face: the vessel of ``sim.plant`` as a vehicle on a MAVLink link.

One job per module:

* ``clock`` — the simulated clock's stamps on the wire;
* ``streams`` — the telemetry streams (ids, order) and their schedule in sim time;
* ``telemetry`` — the telemetry encoders (sensor reading → message, pure);
* ``link`` — the link model (loss, latency, jitter) and the packets in flight;
* ``truth`` — the truth CSV;
* ``services`` — commands and parameters a ground station asks for (pure);
* ``endpoint`` — the vessel on the link: receive, decode setpoints (through
  ``sim.wire.codecs.SETPOINT_CODECS``), apply, publish;
* ``timemodes`` — the two time modes, lockstep and realtime;
* ``run`` — the entry point: settings, link, READY line, exit codes.

The ``[plant]`` section is read by ``sim.plant_config``. ``sim.mavlink_plant`` keeps the
old import path.
"""
