"""CiA 402 (IEC 61800-7-201) device-control state machine: controlword, statusword, states.

Used by both sides: the host (which controlword moves a drive one step towards a wanted
state) and the emulated drive (which state a controlword leads to). Bit meanings follow
CiA 402 part 2:

controlword 0x6040: bit 0 switch on, 1 enable voltage, 2 quick stop (active low),
3 enable operation, 4 new set-point (pp) / homing start (hm), 5 change set immediately
(pp), 6 abs(0)/rel(1) (pp), 7 fault reset (rising edge), 8 halt.

statusword 0x6041: bit 0 ready to switch on, 1 switched on, 2 operation enabled, 3 fault,
4 voltage enabled, 5 quick stop (active low), 6 switch on disabled, 7 warning, 9 remote,
10 target reached, 11 internal limit active, 12 set-point acknowledge (pp) / homing
attained (hm), 13 following error (pp) / homing error (hm).
"""
from __future__ import annotations

import enum

__all__ = ["State", "CW", "SW", "decode_state", "statusword_for", "next_state",
           "command_towards", "MODE_PROFILE_POSITION", "MODE_HOMING", "MODE_CSP", "SUPPORTS_CSP",
           "QS_OPTION_RAMP_THEN_DISABLE", "QS_OPTION_RAMP_AND_STAY"]

MODE_PROFILE_POSITION = 1
MODE_HOMING = 6
MODE_CSP = 8                      # cyclic synchronous position
SUPPORTS_CSP = 0x80               # 0x6502 supported drive modes: bit 7 = csp

# 0x605A quick stop option codes used here
QS_OPTION_RAMP_THEN_DISABLE = 2   # quick-stop ramp, then Switch on disabled
QS_OPTION_RAMP_AND_STAY = 6       # quick-stop ramp, then stay in Quick stop active (holding)


class State(enum.Enum):
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


class CW:
    """Controlword bits and the device-control commands (bits 0..3, 7)."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2          # 0 = quick stop requested
    ENABLE_OPERATION = 1 << 3
    NEW_SET_POINT = 1 << 4       # pp; homing operation start in hm
    CHANGE_SET_IMMEDIATELY = 1 << 5
    RELATIVE = 1 << 6
    FAULT_RESET = 1 << 7
    HALT = 1 << 8

    SHUTDOWN = 0x0006
    SWITCH_ON_CMD = 0x0007
    ENABLE_OPERATION_CMD = 0x000F
    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP_CMD = 0x0002
    DISABLE_OPERATION = 0x0007
    FAULT_RESET_CMD = 0x0080


class SW:
    """Statusword bits."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11
    SET_POINT_ACK = 1 << 12      # homing attained in hm
    FOLLOWING_ERROR = 1 << 13    # homing error in hm
    HOMING_ATTAINED = 1 << 12
    HOMING_ERROR = 1 << 13


# (mask, value) pairs from CiA 402 table "state coding"
_STATE_CODING = [
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
]

_STATE_BITS = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23,
    State.OPERATION_ENABLED: 0x27,
    State.QUICK_STOP_ACTIVE: 0x07,
    State.FAULT_REACTION_ACTIVE: 0x0F,
    State.FAULT: 0x08,
}


def decode_state(statusword: int) -> State:
    """The device-control state coded in a statusword."""
    for mask, value, state in _STATE_CODING:
        if statusword & mask == value:
            return state
    raise ValueError(f"statusword 0x{statusword:04X} codes no CiA 402 state")


def statusword_for(state: State, voltage: bool = True) -> int:
    """State bits (0..3, 5, 6) plus voltage-enabled bit 4 for ``state``."""
    sw = _STATE_BITS[state]
    if voltage and state not in (State.NOT_READY_TO_SWITCH_ON,):
        sw |= SW.VOLTAGE_ENABLED
    return sw


def next_state(state: State, cw: int, prev_cw: int, quick_stop_option: int) -> State:
    """Drive side: the state the controlword ``cw`` leads to (CiA 402 transitions 2..16).

    ``prev_cw`` is the previous controlword (fault reset acts on the rising edge of bit 7).
    Fault reaction and the end of a quick stop are driven by the drive, not by here.
    """
    cmd = cw & 0x8F
    if state == State.FAULT:
        if cw & CW.FAULT_RESET and not prev_cw & CW.FAULT_RESET:
            return State.SWITCH_ON_DISABLED          # transition 15
        return state
    if state in (State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
        return state
    ev = cmd & 0x0F
    disable_voltage = not ev & CW.ENABLE_VOLTAGE
    quick_stop = (ev & (CW.ENABLE_VOLTAGE | CW.QUICK_STOP)) == CW.ENABLE_VOLTAGE
    shutdown = (ev & 0x07) == 0x06
    switch_on = (ev & 0x0F) == 0x07
    enable_op = (ev & 0x0F) == 0x0F
    if state == State.SWITCH_ON_DISABLED:
        return State.READY_TO_SWITCH_ON if shutdown else state                    # 2
    if state == State.READY_TO_SWITCH_ON:
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED                                          # 7
        if switch_on:
            return State.SWITCHED_ON                                                 # 3
        if enable_op:
            return State.OPERATION_ENABLED                                           # 3+4
        return state
    if state == State.SWITCHED_ON:
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED                                          # 10
        if shutdown:
            return State.READY_TO_SWITCH_ON                                          # 6
        if enable_op:
            return State.OPERATION_ENABLED                                           # 4
        return state
    if state == State.OPERATION_ENABLED:
        if disable_voltage:
            return State.SWITCH_ON_DISABLED                                          # 9
        if quick_stop:
            return State.QUICK_STOP_ACTIVE                                           # 11
        if shutdown:
            return State.READY_TO_SWITCH_ON                                          # 8
        if switch_on:
            return State.SWITCHED_ON                                                 # 5
        return state
    if state == State.QUICK_STOP_ACTIVE:
        if disable_voltage:
            return State.SWITCH_ON_DISABLED                                          # 12
        if enable_op and quick_stop_option in (5, 6, 7, 8):
            return State.OPERATION_ENABLED                                           # 16
        return state
    return state


def command_towards(state: State, goal: State) -> int:
    """Host side: the controlword that moves a drive one transition from ``state`` towards ``goal``.

    ``goal`` is one of SWITCH_ON_DISABLED or OPERATION_ENABLED. Never takes transition 16
    (Quick stop active -> Operation enabled): a drive in quick stop is first disabled
    (transition 12) and must come up through the whole sequence — the ``BaseNode402``
    pitfall of re-enabling a quick-stopped drive is avoided by construction.
    A drive in FAULT gets a fault reset only when the caller asks for it separately.
    """
    if goal == State.SWITCH_ON_DISABLED:
        return CW.DISABLE_VOLTAGE
    if goal != State.OPERATION_ENABLED:
        raise ValueError(f"unsupported goal state {goal}")
    return {
        State.SWITCH_ON_DISABLED: CW.SHUTDOWN,
        State.READY_TO_SWITCH_ON: CW.SWITCH_ON_CMD,
        State.SWITCHED_ON: CW.ENABLE_OPERATION_CMD,
        State.OPERATION_ENABLED: CW.ENABLE_OPERATION_CMD,
        State.QUICK_STOP_ACTIVE: CW.DISABLE_VOLTAGE,
        State.FAULT: CW.DISABLE_VOLTAGE,
        State.FAULT_REACTION_ACTIVE: CW.DISABLE_VOLTAGE,
        State.NOT_READY_TO_SWITCH_ON: CW.DISABLE_VOLTAGE,
    }[state]
