"""The CiA 402 drive state machine as data (CiA 402-2 §7.2 / IEC 61800-7-201), as canopen's
profiles/p402.py writes it for the master: statusword values per state, and the controlword
commands with the transition numbers they drive."""

from __future__ import annotations

NOT_READY = "NOT READY TO SWITCH ON"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
OPERATION_ENABLED = "OPERATION ENABLED"
QUICK_STOP = "QUICK STOP ACTIVE"
FAULT_REACTION = "FAULT REACTION ACTIVE"
FAULT = "FAULT"

# Statusword bits 0-6 per state (bit 4 "voltage enabled" set once the power stage is on).
STATUSWORD = {
    NOT_READY: 0x0000,
    SWITCH_ON_DISABLED: 0x0040,
    READY: 0x0031,
    SWITCHED_ON: 0x0033,
    OPERATION_ENABLED: 0x0037,
    QUICK_STOP: 0x0017,
    FAULT_REACTION: 0x001F,
    FAULT: 0x0018,
}
SW_REMOTE = 0x0200  # bit 9: controlled over the network
SW_TARGET_REACHED = 0x0400  # bit 10
CW_FAULT_RESET = 0x0080

# (from state, controlword mask, value, to state, CiA 402 transition number)
TRANSITIONS: tuple[tuple[str, int, int, str, int], ...] = (
    (SWITCH_ON_DISABLED, 0x0087, 0x0006, READY, 2),  # shutdown
    (READY, 0x008F, 0x0007, SWITCHED_ON, 3),  # switch on
    (READY, 0x008F, 0x000F, SWITCHED_ON, 3),  # switch on (enable bit early: 3 then 4 next tick)
    (SWITCHED_ON, 0x008F, 0x000F, OPERATION_ENABLED, 4),  # enable operation
    (OPERATION_ENABLED, 0x008F, 0x0007, SWITCHED_ON, 5),  # disable operation
    (SWITCHED_ON, 0x0087, 0x0006, READY, 6),  # shutdown
    (READY, 0x0082, 0x0000, SWITCH_ON_DISABLED, 7),  # disable voltage
    (READY, 0x0086, 0x0002, SWITCH_ON_DISABLED, 7),  # quick stop
    (OPERATION_ENABLED, 0x0087, 0x0006, READY, 8),  # shutdown
    (OPERATION_ENABLED, 0x0082, 0x0000, SWITCH_ON_DISABLED, 9),  # disable voltage
    (SWITCHED_ON, 0x0082, 0x0000, SWITCH_ON_DISABLED, 10),  # disable voltage
    (SWITCHED_ON, 0x0086, 0x0002, SWITCH_ON_DISABLED, 10),  # quick stop
    (OPERATION_ENABLED, 0x0086, 0x0002, QUICK_STOP, 11),  # quick stop
    (QUICK_STOP, 0x0082, 0x0000, SWITCH_ON_DISABLED, 12),  # disable voltage
    (QUICK_STOP, 0x008F, 0x000F, OPERATION_ENABLED, 16),  # enable operation (if supported)
)


def next_state(state: str, controlword: int, previous_controlword: int) -> tuple[str, int | None]:
    """(new state, transition number or None) for a controlword written in ``state``."""
    if state == FAULT:
        rising = controlword & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET
        return (SWITCH_ON_DISABLED, 15) if rising else (FAULT, None)
    for frm, mask, value, to, number in TRANSITIONS:
        if frm == state and controlword & mask == value:
            return to, number
    return state, None
