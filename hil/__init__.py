"""hexapod.hil: hardware in the loop -- CiA 402 drives over CAN, simulated drives, the full loop.

- :mod:`.settings`   :class:`HilSettings`: bus (interface, channel, bitrate), node ids, scaling,
                     heartbeat and supervision limits (frozen, from TOML, checked)
- :mod:`.protocol`   the wire format: COB-IDs, PDO layouts, scaling, CiA 402 words, EMCY codes
- :mod:`.cia402`     the CiA 402 state machine of a drive
- :mod:`.drive`      six simulated CiA 402 drives (canopen LocalNode + state machine, CSP servo,
                     SYNC-triggered TPDOs, heartbeat, EMCY) moving the simulated plant
- :mod:`.master`     the CANopen master: canopen for NMT/SDO/heartbeat/EMCY, struct PDOs at 1 kHz
- :mod:`.faults`     fault specs (``loss:rate=0.05`` ...) and the injector
- :mod:`.link`       :class:`CanLink`: one drive cycle over CAN (SYNC, TPDOs in, RPDOs out)
- :mod:`.supervisor` freshness, gaps, heartbeats, EMCYs, state changes: events and the controlled stop
- :mod:`.runner`     :func:`run_hil`: the one loop over the CAN link, lockstep or real time
- :mod:`.report`     can.log, loop.csv, summary.json, plots; :func:`run_scenario` assembles a run
- :mod:`.baseline`   :class:`PoseLoop`, a controller without NMPC for tests and overhead figures
- ``hexapod_drive.eds``  the drive's object dictionary

The protocol is documented in docs/hil.md.
"""

from .exceptions import BusError, ConfigurationError, HilError, HilInputError
from .faults import FAULT_KINDS, Fault, FaultInjector, parse_fault
from .master import Cia402Master, FrameLog
from .drive import DriveSimulator, eds_path
from .runner import HilResult, run_hil
from .supervisor import Event
from .settings import HilSettings

__all__ = ["BusError", "ConfigurationError", "HilError", "HilInputError", "FAULT_KINDS", "Fault", "FaultInjector",
           "parse_fault", "Cia402Master", "FrameLog", "DriveSimulator", "eds_path", "Event", "HilResult", "run_hil",
           "HilSettings"]
