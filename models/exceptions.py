"""Exceptions of hexapod-mpc.

Every error that the project raises on purpose derives from :class:`HexapodError`::

    HexapodError
     +-- InputError (also a ValueError)      bad input at a boundary: an input file (machine,
     |    |                                  scenario, study, plan, HIL config), a fault spec,
     |    |                                  a command-line value, a public API argument
     |    +-- PoseInputError                 a pose array or pose file with the wrong shape or values
     +-- ForwardKinematicsError (also a RuntimeError)
     |                                       Newton's method did not converge to the actuator positions
     +-- CompilerUnavailable (also a RuntimeError)
     |                                       no C compiler: the CasADi virtual machine is used instead
     +-- NMPCWorkerError (also a RuntimeError)
     |                                       the NMPC's worker process did not start, failed or disagrees
     +-- HilError (also a RuntimeError)      in :mod:`hexapod.hil.exceptions`: the HIL run could not go on

Every input file is read by :mod:`hexapod.models.schema`; its errors are one line
``file: key = value: why`` (``examples/figure8.toml: limits.alpha_kp = '45 dg': unknown angle
unit 'dg'; expected rad or deg``), the file part only when the value came from a file
(:attr:`InputError.file`). Messages name the quantity, the index, the value and the limit
where there is one. The command line turns an :class:`InputError` into exit status 2 and one
line on stderr.
"""

from __future__ import annotations


class HexapodError(Exception):
    """Base class of all errors raised on purpose by hexapod-mpc."""


class InputError(HexapodError, ValueError):
    """Bad input at a boundary (file, command line, public API)."""

    def __init__(self, message: str, file: str | None = None):
        super().__init__(message)
        self.file = file
        """The input file the message starts with, None when it names none."""


class PoseInputError(InputError):
    """A pose (or batch of poses) with a wrong shape or non-finite entries."""


class ForwardKinematicsError(HexapodError, RuntimeError):
    """Forward kinematics (Newton from a start pose) did not converge."""


class CompilerUnavailable(HexapodError, RuntimeError):
    """No working C compiler was found for the compiled path."""


class NMPCWorkerError(HexapodError, RuntimeError):
    """The NMPC's worker process did not start in time, failed, or was asked out of order."""
