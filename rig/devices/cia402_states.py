"""The CiA 402 power drive state machine: states, the controlword's commands, the statusword.

Pure functions of the standard (CiA 402-2, "device control"), kept apart from the drive that
uses them (rig/devices/cia402.py) so that the table can be read, and tested, against the
standard's own figure. Transition numbers are the standard's; those the drive makes by itself
(0 and 1 at power-up, 13 on a fault, 14 when the fault reaction is done) are not controlword
commands and are the drive's to take.

Quick stop is emulated as quick stop option code 6 ("slow down on the quick stop ramp and
stay in QUICK STOP ACTIVE"): in torque mode the ramp is a zero torque, and the drive leaves
the state by transition 12 (disable voltage) or 16 (enable operation) only.
"""

from __future__ import annotations

from enum import IntEnum


class State(IntEnum):
    """The eight states; the numbers are the rig's (its `Drive.state`), not the standard's."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# Statusword bits 0-3, 5 and 6 (ready to switch on, switched on, operation enabled, fault,
# quick stop, switch on disabled) of each state, as the standard's table gives them.
_STATE_BITS = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0023,
    State.OPERATION_ENABLED: 0x0027,
    State.QUICK_STOP_ACTIVE: 0x0007,
    State.FAULT_REACTION_ACTIVE: 0x000F,
    State.FAULT: 0x0008,
}
VOLTAGE_ENABLED = 0x0010  # bit 4: the DC bus is up
REMOTE = 0x0200  # bit 9: the controlword is obeyed from the bus
FAULT_RESET = 0x0080  # controlword bit 7, acting on its rising edge


def statusword(state: State, voltage: bool = True) -> int:
    """The statusword in `state` (with the voltage-enabled and remote bits)."""
    return _STATE_BITS[state] | (VOLTAGE_ENABLED if voltage else 0) | REMOTE


def command(controlword: int) -> str | None:
    """The device control command a controlword gives (bits 7, 3, 2, 1, 0), or None.

    "shutdown" 0xxx x110, "switch on" 0xxx 0111 (also "disable operation"),
    "enable operation" 0xxx 1111 (also "switch on + enable operation"),
    "disable voltage" 0xxx xx0x, "quick stop" 0xxx x01x; bit 7 set: fault reset, whose
    effect is on the rising edge only (see `transition`)."""
    if controlword & FAULT_RESET:
        return None
    if controlword & 0x02 == 0:
        return "disable voltage"
    if controlword & 0x06 == 0x02:
        return "quick stop"
    if controlword & 0x07 == 0x06:
        return "shutdown"
    if controlword & 0x0F == 0x07:
        return "switch on"
    return "enable operation"  # 0x0F: the remaining combination of bits 3-0


# (state, command) -> (new state, the standard's transition numbers)
_TRANSITIONS: dict[tuple[State, str], tuple[State, tuple[int, ...]]] = {
    (State.SWITCH_ON_DISABLED, "shutdown"): (State.READY_TO_SWITCH_ON, (2,)),
    (State.READY_TO_SWITCH_ON, "switch on"): (State.SWITCHED_ON, (3,)),
    (State.READY_TO_SWITCH_ON, "enable operation"): (State.OPERATION_ENABLED, (3, 4)),
    (State.READY_TO_SWITCH_ON, "disable voltage"): (State.SWITCH_ON_DISABLED, (7,)),
    (State.READY_TO_SWITCH_ON, "quick stop"): (State.SWITCH_ON_DISABLED, (7,)),
    (State.SWITCHED_ON, "enable operation"): (State.OPERATION_ENABLED, (4,)),
    (State.SWITCHED_ON, "shutdown"): (State.READY_TO_SWITCH_ON, (6,)),
    (State.SWITCHED_ON, "disable voltage"): (State.SWITCH_ON_DISABLED, (10,)),
    (State.SWITCHED_ON, "quick stop"): (State.SWITCH_ON_DISABLED, (10,)),
    (State.OPERATION_ENABLED, "switch on"): (State.SWITCHED_ON, (5,)),
    (State.OPERATION_ENABLED, "shutdown"): (State.READY_TO_SWITCH_ON, (8,)),
    (State.OPERATION_ENABLED, "disable voltage"): (State.SWITCH_ON_DISABLED, (9,)),
    (State.OPERATION_ENABLED, "quick stop"): (State.QUICK_STOP_ACTIVE, (11,)),
    (State.QUICK_STOP_ACTIVE, "disable voltage"): (State.SWITCH_ON_DISABLED, (12,)),
    (State.QUICK_STOP_ACTIVE, "enable operation"): (State.OPERATION_ENABLED, (16,)),
}


def transition(state: State, controlword: int, previous: int) -> tuple[State, tuple[int, ...]]:
    """The state after a controlword (`previous`: the one before it, for fault reset's edge),
    and the transitions taken; a command that has no transition from `state` changes nothing."""
    if state == State.FAULT:
        if controlword & FAULT_RESET and not previous & FAULT_RESET:
            return State.SWITCH_ON_DISABLED, (15,)
        return state, ()
    cmd = command(controlword)
    if cmd is None:
        return state, ()
    return _TRANSITIONS.get((state, cmd), (state, ()))
