"""The wire layer between the master and the six drives, used by both and by nothing else.

COB-IDs, object dictionary indices by name (:class:`OD`), the PDO layouts (:data:`PDO_LAYOUTS`:
the objects mapped and their structs), the scaling of counts and force units, NMT states, the
CiA 402 words and states, EMCY codes, and the EDS (:func:`eds_path`). Every multi-byte field is
little endian (CiA 301). docs/hil.md, "Protocol", tabulates the same for people and
``hexapod_drive.eds`` for CANopen tools.

Scaling: positions in counts of ``count_scale`` m (0.1 um), velocity in counts/s, forces
(torque offset, torque actual) in thousandths of the rated force 0x6076.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import NamedTuple

from canopen.nmt import NMT_STATES
from canopen.profiles.p402 import State402

__all__ = [
    "COB_NMT", "COB_SYNC", "EMCY_BASE", "TPDO1_BASE", "TPDO2_BASE", "RPDO1_BASE", "SDO_TX_BASE",
    "SDO_RX_BASE", "HEARTBEAT_BASE", "OD", "PdoLayout", "PDO_LAYOUTS", "MAPPINGS", "RPDO1_LAYOUT", "TPDO1_LAYOUT", "TPDO2_LAYOUT", "TPDO1", "TPDO2", "RPDO1", "EMCY", "Controlword",
    "DriveState", "EmcyCode", "NmtState", "Scaling", "state_from_statusword", "frame_bits", "eds_path", "MODE_CSP",
    "DEVICE_TYPE", "SW_FOLLOWING_ERROR", "SW_INTERNAL_LIMIT", "SW_REMOTE", "SW_TARGET_REACHED", "SW_FOLLOWS_COMMAND",
    "SW_WARNING", "SW_FAULT", "MODE_IP", "MODE_HOMING", "MODE_BIT", "MODE_NAMES", "CW_OPERATION_MODE",
    "SW_HOMING_ATTAINED", "SW_HOMING_ERROR", "DI_NEGATIVE_LIMIT", "DI_POSITIVE_LIMIT", "DI_HOME_SWITCH", "standard_eds_path",
]


def eds_path() -> Path:
    """The object dictionary of the project's own drive (with its manufacturer objects 0x2001,
    0x2100, 0x2102, 0x2103), shipped with the package."""
    return Path(str(resources.files("hexapod.hil").joinpath("hexapod_drive.eds")))


def standard_eds_path() -> Path:
    """The object dictionary of the default simulated drive: CiA 301/402 objects only (CSP, IP,
    homing; the factor group; RPDO deadline monitoring 0x1400:05), shipped with the package."""
    return Path(str(resources.files("hexapod.hil").joinpath("cia402_drive.eds")))


class OD(IntEnum):
    """Object dictionary indices of ``hexapod_drive.eds`` (units and types: docs/hil.md)."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    CYCLE_PERIOD = 0x1006
    SYNC_WINDOW = 0x1007  # synchronous window length, us (0: none)
    CONSUMER_HEARTBEAT = 0x1016  # sub 1: (producer node id << 16) | ms
    PRODUCER_HEARTBEAT = 0x1017
    SYNC_OVERFLOW = 0x1019
    RPDO1_COMMUNICATION = 0x1400
    RPDO1_MAPPING = 0x1600
    TPDO1_COMMUNICATION = 0x1800
    TPDO2_COMMUNICATION = 0x1801
    TPDO1_MAPPING = 0x1A00
    TPDO2_MAPPING = 0x1A01
    SAMPLE_SYNC = 0x2001  # SYNC counter of the sample, echoed in both TPDOs
    POSITION_SCALE = 0x2100  # pm per count
    QUICK_STOP_JERK = 0x2102
    SETPOINT_TIMEOUT = 0x2103  # drive cycles without an RPDO before the drive faults
    ABORT_CONNECTION = 0x6007
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    QUICK_STOP_OPTION = 0x605A
    FAULT_REACTION_OPTION = 0x605E
    MODES_OF_OPERATION = 0x6060
    MODES_DISPLAY = 0x6061
    POSITION_ACTUAL = 0x6064
    FOLLOWING_ERROR_WINDOW = 0x6065
    FOLLOWING_ERROR_TIMEOUT = 0x6066
    VELOCITY_ACTUAL = 0x606C
    RATED_FORCE = 0x6076  # CiA 402's motor rated torque: the actuator's rated force, mN
    TORQUE_ACTUAL = 0x6077
    TARGET_POSITION = 0x607A
    SOFTWARE_LIMIT = 0x607D  # sub 1 minimum, sub 2 maximum
    QUICK_STOP_DECELERATION = 0x6085
    TORQUE_OFFSET = 0x60B2
    INTERPOLATION_PERIOD = 0x60C2  # sub 1 value, sub 2 index: value * 10^index s
    IDENTITY = 0x1018  # sub 1 vendor id, sub 2 product code, sub 3 revision, sub 4 serial
    SHUTDOWN_OPTION = 0x605B
    DISABLE_OPERATION_OPTION = 0x605C
    HALT_OPTION = 0x605D
    MAX_TORQUE = 0x6072  # thousandths of the rated force 0x6076
    HOME_OFFSET = 0x607C
    MAX_MOTOR_SPEED = 0x6080  # motor revolutions per minute
    ENCODER_RESOLUTION = 0x608F  # sub 1 increments, sub 2 motor revolutions
    GEAR_RATIO = 0x6091  # sub 1 motor revolutions, sub 2 shaft revolutions
    FEED_CONSTANT = 0x6092  # sub 1 feed (position units), sub 2 shaft revolutions
    HOMING_METHOD = 0x6098
    HOMING_SPEEDS = 0x6099  # sub 1 search for switch, sub 2 search for zero: velocity units (counts/s)
    HOMING_ACCELERATION = 0x609A  # acceleration units (counts/s^2)
    DIGITAL_INPUTS = 0x60FD  # bit 0 negative limit switch, bit 1 positive limit switch, bit 2 home switch
    IP_SUB_MODE = 0x60C0
    IP_DATA = 0x60C1  # sub 1: the interpolated position mode's target
    IP_DATA_CONFIGURATION = 0x60C4  # sub 1 max buffer size, 2 actual size, 3 organisation (0 FIFO, 1 ring), 4 position, 5 record size, 6 clear
    SUPPORTED_MODES = 0x6502  # bit 5 homing, bit 6 interpolated position, bit 7 cyclic synchronous position

COB_NMT = 0x000
COB_SYNC = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
HEARTBEAT_BASE = 0x700

# the cyclic PDOs: layout, and the objects the master maps into them (the EDS defaults)
TPDO1 = struct.Struct("<HiB")
"""statusword, position actual (counts), SYNC counter of the sample."""
TPDO2 = struct.Struct("<ihB")
"""velocity actual (counts/s), torque actual (thousandths of rated force), SYNC counter."""
RPDO1 = struct.Struct("<Hih")
"""controlword, target position (counts), torque offset (thousandths of rated force)."""


class PdoLayout(NamedTuple):
    """One cyclic PDO: RPDO (to the drive) or TPDO, its number, COB-ID base, objects and struct."""

    receive: bool
    number: int
    cob_base: int
    objects: tuple[OD, ...]
    struct: struct.Struct


RPDO1_LAYOUT = PdoLayout(True, 1, RPDO1_BASE, (OD.CONTROLWORD, OD.TARGET_POSITION, OD.TORQUE_OFFSET), RPDO1)
TPDO1_LAYOUT = PdoLayout(False, 1, TPDO1_BASE, (OD.STATUSWORD, OD.POSITION_ACTUAL, OD.SAMPLE_SYNC), TPDO1)
TPDO2_LAYOUT = PdoLayout(False, 2, TPDO2_BASE, (OD.VELOCITY_ACTUAL, OD.TORQUE_ACTUAL, OD.SAMPLE_SYNC), TPDO2)
PDO_LAYOUTS = (RPDO1_LAYOUT, TPDO1_LAYOUT, TPDO2_LAYOUT)
"""The vendor mapping (the EDS defaults): the SYNC counter echo 0x2001 in both TPDOs."""
MAPPINGS: dict[str, tuple[PdoLayout, ...]] = {
    "csp-ff": (RPDO1_LAYOUT,
               PdoLayout(False, 1, TPDO1_BASE, (OD.STATUSWORD, OD.POSITION_ACTUAL, OD.TORQUE_ACTUAL), struct.Struct("<Hih"))),
    "csp": (PdoLayout(True, 1, RPDO1_BASE, (OD.CONTROLWORD, OD.TARGET_POSITION), struct.Struct("<Hi")),
            PdoLayout(False, 1, TPDO1_BASE, (OD.STATUSWORD, OD.POSITION_ACTUAL), struct.Struct("<Hi"))),
    "vendor": PDO_LAYOUTS,
}
"""The PDO mappings the master can set up, by name (``hil.pdo_mapping``; docs/hil.md):

- ``csp-ff``: RPDO1 {controlword, target position, torque offset 0x60B2}, TPDO1 {statusword,
  position actual, torque actual 0x6077}: CiA 402 objects only, 8 + 8 bytes per drive; the
  force feed-forward reaches the drive and the force it applied comes back for the estimator;
- ``csp``: RPDO1 {controlword, target position}, TPDO1 {statusword, position actual}, 6 + 6
  bytes: the smallest CSP mapping; no force feed-forward, the estimator predicts with the
  commanded feed-forward;
- ``vendor``: the project's own drive: RPDO1 as ``csp-ff``, TPDO1 {statusword, position, SYNC
  counter echo 0x2001}, TPDO2 {velocity, torque, 0x2001}: 8 + 7 + 7 bytes, needs the
  manufacturer object 0x2001.

Feedback freshness: with 0x2001 mapped, by the echoed counter; otherwise by receive time (a
TPDO received after this cycle's SYNC was sent is this cycle's)."""
EMCY = struct.Struct("<HBIB")
"""error code, error register, time of the fault (ms since the first SYNC), 0."""

MODE_CSP = 8
"""Modes of operation 0x6060: cyclic synchronous position."""
MODE_IP = 7
"""Modes of operation 0x6060: interpolated position (target in 0x60C1:1, controlword bit 4)."""
MODE_HOMING = 6
"""Modes of operation 0x6060: homing (started by controlword bit 4)."""
MODE_BIT = {MODE_HOMING: 1 << 5, MODE_IP: 1 << 6, MODE_CSP: 1 << 7}
"""The bit of each mode in the supported drive modes 0x6502."""
MODE_NAMES = {MODE_HOMING: "homing", MODE_IP: "interpolated position", MODE_CSP: "cyclic synchronous position"}
CW_OPERATION_MODE = 1 << 4
"""Controlword bit 4: IP: enable interpolation; homing: start homing."""
SW_HOMING_ATTAINED = 1 << 12
"""Homing mode: homing attained (with bit 10 target reached: homing completed)."""
SW_HOMING_ERROR = 1 << 13
DEVICE_TYPE = 0x00020192
"""0x1000: CiA 402 (0x0192), servo drive (0x0002)."""


class NmtState(IntEnum):
    """NMT states as sent in the heartbeat."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F

    @classmethod
    def of(cls, name: str) -> "NmtState":
        """The state canopen calls ``name`` ('PRE-OPERATIONAL', 'INITIALISING' for boot-up, ...)."""
        return cls(_NMT_CODE[name])


_NMT_CODE = {name: code for code, name in NMT_STATES.items()}


class Controlword(IntEnum):
    """CiA 402 device control commands (controlword 0x6040, bits 0-3 and 7)."""

    DISABLE_VOLTAGE = 0x0000
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    DISABLE_OPERATION = 0x0007
    ENABLE_OPERATION = 0x000F
    QUICK_STOP = 0x0002
    FAULT_RESET = 0x0080


class DriveState(IntEnum):
    """CiA 402 power drive states (decoded from the statusword)."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# statusword bits of the state (mask, value) per CiA 402, as canopen's profile tabulates them
_STATE_BITS = {DriveState[name.replace(" ", "_")]: bits for name, bits in State402.SW_MASK.items()}
STATE_STATUSWORD = {state: value for state, (_, value) in _STATE_BITS.items()}
"""The state bits of the statusword of each state (bit 4 'voltage enabled' is added by the drive
when its power stage is on)."""
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
DI_NEGATIVE_LIMIT, DI_POSITIVE_LIMIT, DI_HOME_SWITCH = 1 << 0, 1 << 1, 1 << 2
"""Digital inputs 0x60FD (CiA 402): the limit switches and the home switch, 1 = active."""
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWS_COMMAND = 1 << 12
"""CSP: the drive follows the target position."""
SW_FOLLOWING_ERROR = 1 << 13
"""CSP: following error (|target - actual| > 0x6065 for longer than 0x6066)."""


@functools.lru_cache(maxsize=4096)
def state_from_statusword(statusword: int) -> DriveState | None:
    """The CiA 402 state the statusword reports (None for a pattern that is no state)."""
    for state, (mask, value) in _STATE_BITS.items():
        if statusword & mask == value:
            return state
    return None


class EmcyCode(IntEnum):
    """EMCY error codes the simulated drives send (CiA 301 / CiA 402 code table)."""

    ERROR_RESET = 0x0000
    """No error any more (sent on fault reset)."""
    OVER_CURRENT = 0x2310
    """Continuous over-current: the default of an injected ``drive-fault``."""
    HEARTBEAT = 0x8130
    """Life guard or heartbeat error: the master's heartbeat was not heard for 0x1016's time."""
    RPDO_TIMEOUT = 0x8250
    """RPDO time out: no setpoint for longer than the RPDO event timer 0x1400:05 (deadline
    monitoring) or the vendor setpoint time out 0x2103."""
    SYNC_LOST = 0x8100
    """Communication (generic): no SYNC for longer than the drive's SYNC supervision allows."""
    FOLLOWING_ERROR = 0x8611
    """Following error: |target - actual| > 0x6065 for longer than 0x6066."""
    OBJECTS_LOST = 0x8110
    """CAN overrun, objects lost (CiA 301): an interpolation record that found the FIFO input
    buffer 0x60C4 full was dropped (CiA 402 has no code of its own for the IP buffer)."""


ERROR_REGISTER = {EmcyCode.ERROR_RESET: 0x00, EmcyCode.OVER_CURRENT: 0x03, EmcyCode.HEARTBEAT: 0x11,
                  EmcyCode.RPDO_TIMEOUT: 0x11, EmcyCode.SYNC_LOST: 0x11, EmcyCode.FOLLOWING_ERROR: 0x21,
                  EmcyCode.OBJECTS_LOST: 0x11}
"""Error register 0x1001 sent with each code (bit 0 generic, 1 current, 4 communication,
5 device profile specific)."""


@dataclass(frozen=True)
class Scaling:
    """Counts and force units <-> SI, for one configuration."""

    count_scale: float
    """m per count."""
    rated_force: float
    """N (0x6076); one force unit is rated_force / 1000."""

    def counts(self, theta: float) -> int:
        return int(round(theta / self.count_scale))

    def position(self, counts: int) -> float:
        return counts * self.count_scale

    def force_units(self, force: float) -> int:
        """Thousandths of the rated force, saturated to int16."""
        u = int(round(force * 1000.0 / self.rated_force))
        return -32768 if u < -32768 else 32767 if u > 32767 else u

    def force(self, units: int) -> float:
        return units * self.rated_force / 1000.0


def frame_bits(dlc: int) -> tuple[int, int]:
    """(nominal, worst case with bit stuffing) bits of a classical CAN frame with an 11-bit id and
    ``dlc`` data bytes, including the 3-bit intermission: 47 + 8 dlc, and the stuff bits of the
    34 + 8 dlc stuffed bits, at most one per four after the first five."""
    nominal = 47 + 8 * dlc
    stuffed = 34 + 8 * dlc
    return nominal, nominal + (stuffed - 1) // 4
