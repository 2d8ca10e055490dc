"""Exceptions of the hardware-in-the-loop package.

They extend the project's hierarchy (:mod:`hexapod.models.exceptions`)::

    HexapodError
     +-- InputError (also a ValueError)      bad HIL settings, fault spec, node ids, interface, ...
     +-- HilError (also a RuntimeError)      the HIL run could not go on
          +-- BusError                       the CAN interface could not be opened or failed
          +-- ConfigurationError             a drive refused or answered wrongly during set-up
                                             (SDO abort or timeout, wrong device type, mode
                                             not accepted, state machine did not enable)
          +-- RunFailed                      one of these, after the run's files were written
                                             (its ``paths``: the CAN log, the summary)

Faults that happen while the loop runs (lost frames, a lost heartbeat, an EMCY, a drive in
FAULT, bus-off) are not exceptions: they are events with a reaction, recorded in the run's
log and summary (:class:`hexapod.hil.runner.Event`). Messages name the quantity, the index
(node id), the value and the limit where there is one.
"""

from __future__ import annotations

from pathlib import Path

from hexapod.models.exceptions import HexapodError

__all__ = ["BusError", "ConfigurationError", "HilError", "RunFailed"]


class HilError(HexapodError, RuntimeError):
    """The HIL run could not go on (set-up failed, the bus failed before the loop started)."""


class BusError(HilError):
    """The CAN interface could not be opened or failed outside the cyclic loop."""


class ConfigurationError(HilError):
    """A drive refused or answered wrongly while the master configured it."""


class RunFailed(HilError):
    """A HIL run that could not go on (``cause``: the BusError, ConfigurationError, ...), whose
    files were written all the same (``paths``: the CAN log up to the failure, the summary)."""

    def __init__(self, cause: HilError, paths: list[Path]):
        super().__init__(str(cause))
        self.cause, self.paths = cause, list(paths)
