"""The bridge's states and the commands a ground station may give it.

:func:`decide` is the table of the module docstring of :mod:`bridge.gcs.frontend`, as a
pure function of the state and the command: the COMMAND_ACK result and the transition to
make (:data:`START`, a state, or None). The front end applies the transition
(:meth:`bridge.gcs.frontend.GcsFrontEnd.start`, ``set_mode``) and answers.
"""

from __future__ import annotations

from typing import NamedTuple

from sim.wire.mav import mavlink

WAITING, STOPPED, RUNNING, HOLDING = 0, 1, 2, 3
STATE_NAMES = {WAITING: "waiting for a mission", STOPPED: "stopped", RUNNING: "running",
               HOLDING: "holding"}
#: a transition: start following (from stopped: γ re-seated; from holding: resume)
START = "start"


class Decision(NamedTuple):
    result: int                 # MAV_RESULT_* for the COMMAND_ACK
    to: int | str | None        # START, a state (HOLDING, STOPPED), or None: no change
    why: str = ""               # said with the state change


def decide(mode: int, command: int, param1: float) -> Decision:
    """What a COMMAND_LONG/COMMAND_INT to the bridge does in state ``mode``.

    Parameters
    ----------
    mode : the bridge's state (WAITING, STOPPED, RUNNING, HOLDING)
    command, param1 : the command's number and its first parameter

    Returns
    -------
    A :class:`Decision`: start is DENIED while waiting for a mission, a hold only
    while running; an unknown command is UNSUPPORTED.
    """
    accepted, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED

    def start(why: str) -> Decision:
        return Decision(denied, None) if mode == WAITING else Decision(accepted, START, why)

    if command == mavlink.MAV_CMD_MISSION_START:
        return start("MISSION_START")
    if command == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
        if param1 == 0:
            if mode == RUNNING:
                return Decision(accepted, HOLDING, "DO_PAUSE_CONTINUE 0")
            return Decision(accepted if mode == HOLDING else denied, None)
        if param1 == 1:
            return start("DO_PAUSE_CONTINUE 1") if mode in (HOLDING, RUNNING) \
                else Decision(denied, None)
        return Decision(denied, None)
    if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        if param1 == 0:
            return Decision(accepted, STOPPED if mode != WAITING else None, "disarmed")
        if param1 == 1:
            return start("armed")
        return Decision(denied, None)
    return Decision(mavlink.MAV_RESULT_UNSUPPORTED, None)


def command_ack(msg, result: int):
    """The COMMAND_ACK answering ``msg`` with ``result``, to its sender."""
    return mavlink.MAVLink_command_ack_message(
        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
