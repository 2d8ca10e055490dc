"""Opening the bus from configuration, and the frame type of the cyclic path.

``open_bus(kwargs)`` is the only place a python-can bus is created: ``interface``, ``channel``
and ``bitrate`` come from :class:`~hexapod.hil.settings.HilSettings`, so the same code runs on the
``virtual`` interface (tests, simulation) and on ``socketcan`` or any other python-can interface.
"""

from __future__ import annotations

from typing import Any

import can

from .exceptions import BusError

__all__ = ["Frame", "frame", "open_bus"]


def open_bus(kwargs: dict[str, Any]) -> can.BusABC:
    """``can.Bus(**kwargs)``; a failure (no such device, driver missing) raises BusError naming the
    interface and channel."""
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ImportError, ValueError) as err:
        raise BusError(f"cannot open CAN interface {kwargs.get('interface')!r} channel {kwargs.get('channel')!r}: {err}") from err


class Frame(can.Message):
    """A ``can.Message`` whose deep copy is a field copy.

    python-can's ``virtual`` bus deep-copies each frame once per receiving bus handle, and
    ``Message.__deepcopy__`` rebuilds the message through ``Message.__init__`` and
    ``copy.deepcopy`` of the data: with 20 frames per drive cycle the largest single cost of a
    lockstep cycle (``benchmarks/bench_hil.py``, docs/hil.md). This copy is equivalent (every
    field copied, the data as a new ``bytearray``) and much cheaper. On other interfaces nothing
    changes: they do not copy.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: Any) -> "Frame":
        new = _new(Frame)
        new.timestamp = self.timestamp
        new.arbitration_id = self.arbitration_id
        new.is_extended_id = self.is_extended_id
        new.is_remote_frame = self.is_remote_frame
        new.is_error_frame = self.is_error_frame
        new.channel = self.channel
        new.dlc = self.dlc
        new.data = bytearray(self.data)
        new.is_fd = self.is_fd
        new.is_rx = self.is_rx
        new.bitrate_switch = self.bitrate_switch
        new.error_state_indicator = self.error_state_indicator
        return new


def frame(cob_id: int, data: bytes) -> Frame:
    """A classical CAN data frame with an 11-bit identifier (the fields as ``can.Message(
    arbitration_id=cob_id, data=data, is_extended_id=False)`` sets them, without its keyword
    handling: about half the time, 20 frames per drive cycle)."""
    new = _new(Frame)
    new.timestamp = 0.0
    new.arbitration_id = cob_id
    new.is_extended_id = False
    new.is_remote_frame = False
    new.is_error_frame = False
    new.channel = None
    payload = bytearray(data)
    new.data = payload
    new.dlc = len(payload)
    new.is_fd = False
    new.is_rx = True
    new.bitrate_switch = False
    new.error_state_indicator = False
    return new


_new = can.Message.__new__
