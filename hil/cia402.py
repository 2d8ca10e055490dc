"""The CiA 402 power drive state machine, as the simulated drive runs it.

canopen's ``LocalNode`` gives the object dictionary and the SDO server but no device profile:
this class is the drive's state machine (CiA 402 figure "state machine", transitions 0-16),
driven by the controlword 0x6040 and by the drive's own faults, and it composes the statusword
0x6041::

    >>> sm = StateMachine()                         # SWITCH ON DISABLED after initialisation
    >>> sm.controlword(0x06); sm.controlword(0x07); sm.controlword(0x0F)
    >>> sm.state
    <DriveState.OPERATION_ENABLED: 4>

Commands are decoded from bits 0-3 and 7 as CiA 402 table "device control commands"; fault
reset acts on the rising edge of bit 7. Quick stop option code 0x605A = 6 is implemented: the
drive decelerates on its quick-stop ramp and stays in QUICK STOP ACTIVE, holding position, until
``disable voltage`` (transition 12) or ``enable operation`` (transition 16). A fault (transition
13) leads to FAULT REACTION ACTIVE, in which the drive decelerates on the quick-stop ramp (fault
reaction option code 0x605E = 2); :meth:`fault_reaction_done` then enters FAULT (transition 14).
"""

from __future__ import annotations

from .protocol import (STATE_STATUSWORD, SW_FOLLOWS_COMMAND, SW_REMOTE, SW_VOLTAGE_ENABLED, Controlword,
                       DriveState)

__all__ = ["StateMachine", "decode_command"]

_POWERED = (DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED,
            DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE)


def decode_command(cw: int) -> Controlword:
    """The device control command of a controlword (bit 7 set reads as FAULT_RESET)."""
    if cw & 0x80:
        return Controlword.FAULT_RESET
    if not cw & 0x02:
        return Controlword.DISABLE_VOLTAGE
    if not cw & 0x04:
        return Controlword.QUICK_STOP
    if not cw & 0x01:
        return Controlword.SHUTDOWN
    if not cw & 0x08:
        return Controlword.SWITCH_ON  # the same bits as DISABLE_OPERATION
    return Controlword.ENABLE_OPERATION


_S, _C = DriveState, Controlword
_TRANSITIONS = {  # (state, command) -> state, with the transition's number; a fault reset outside FAULT does nothing
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
    (_S.OPERATION_ENABLED, _C.DISABLE_OPERATION): _S.SWITCHED_ON,  # 5 (the bits of SWITCH_ON)
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3 + 4
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
    (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 16 (quick stop option code 6)
}


class StateMachine:
    """One drive's CiA 402 state, its transitions and its statusword."""

    def __init__(self) -> None:
        # transitions 0 and 1 (initialisation) are immediate in the simulation
        self.state = DriveState.SWITCH_ON_DISABLED
        self._last_cw = 0
        self.fault_pending = False
        """A fault condition that is still present (fault reset does not clear it)."""

    @property
    def torque_on(self) -> bool:
        """The power stage produces force (the brake is released)."""
        return self.state in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE,
                              DriveState.FAULT_REACTION_ACTIVE)

    def controlword(self, cw: int) -> tuple[DriveState, DriveState]:
        """Apply a controlword; returns (state before, state after)."""
        before = self.state
        rising_reset = bool(cw & 0x80) and not self._last_cw & 0x80
        self._last_cw = cw
        if self.state == DriveState.FAULT:
            if rising_reset and not self.fault_pending:
                self.state = DriveState.SWITCH_ON_DISABLED  # 15
        elif self.state != DriveState.FAULT_REACTION_ACTIVE:  # no command acts during the fault reaction
            self.state = _TRANSITIONS.get((self.state, decode_command(cw)), self.state)
        return before, self.state

    def fault(self) -> DriveState:
        """A fault occurred (transition 13); returns the state before."""
        before = self.state
        self.fault_pending = True
        if self.state != DriveState.FAULT:
            self.state = DriveState.FAULT_REACTION_ACTIVE if self.torque_on else DriveState.FAULT
        return before

    def fault_reaction_done(self) -> None:
        """The fault reaction (quick-stop ramp) has come to rest (transition 14)."""
        if self.state == DriveState.FAULT_REACTION_ACTIVE:
            self.state = DriveState.FAULT

    def clear_fault_condition(self) -> None:
        """The cause of the fault is gone: a fault reset may now leave FAULT."""
        self.fault_pending = False

    def statusword(self, extra: int = 0) -> int:
        """Statusword 0x6041: the state's bits, voltage enabled, remote, CSP 'follows command',
        and ``extra`` (following error, internal limit, warning)."""
        return _BASE_STATUSWORD[self.state] | extra


def _base_statusword(state: DriveState) -> int:
    sw = STATE_STATUSWORD[state] | SW_REMOTE
    if state in _POWERED:
        sw |= SW_VOLTAGE_ENABLED
    if state == DriveState.OPERATION_ENABLED:
        sw |= SW_FOLLOWS_COMMAND
    return sw


_BASE_STATUSWORD = {state: _base_statusword(state) for state in STATE_STATUSWORD}
"""The statusword of each state without the extra bits."""
