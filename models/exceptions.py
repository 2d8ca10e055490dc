"""Exceptions of hexapod-mpc.

Every error that the project raises on purpose derives from :class:`HexapodError`::

    HexapodError
     +-- InputError (also a ValueError)      bad input at a boundary: file, CLI, public API
     |    +-- MachineFileError               a machine TOML file that cannot describe a machine
     |    +-- PoseInputError                 a pose array or pose file with the wrong shape or values
     +-- ForwardKinematicsError (also a RuntimeError)
     |                                       Newton's method did not converge to the actuator positions
     +-- CompilerUnavailable (also a RuntimeError)
     |                                       no C compiler: the CasADi virtual machine is used instead
     +-- NMPCWorkerError (also a RuntimeError)
                                             the NMPC's worker process did not start, failed or disagrees

Messages name the quantity, the index, the value and the limit where there is one.
The command line turns an :class:`InputError` into exit status 2 and one line on stderr.
"""

from __future__ import annotations


class HexapodError(Exception):
    """Base class of all errors raised on purpose by hexapod-mpc."""


class InputError(HexapodError, ValueError):
    """Bad input at a boundary (file, command line, public API)."""


class MachineFileError(InputError):
    """A machine description that is malformed or physically impossible."""


class PoseInputError(InputError):
    """A pose (or batch of poses) with a wrong shape or non-finite entries."""


class ForwardKinematicsError(HexapodError, RuntimeError):
    """Forward kinematics (Newton from a start pose) did not converge."""


class CompilerUnavailable(HexapodError, RuntimeError):
    """No working C compiler was found for the compiled path."""


class NMPCWorkerError(HexapodError, RuntimeError):
    """The NMPC's worker process did not start in time, failed, or was asked out of order."""
