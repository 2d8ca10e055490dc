"""Drive profiles: what the master knows about a drive model beyond its object dictionary.

A drive is matched to a profile by the identity it reports at set-up (0x1018 vendor id and
product code, and the device type 0x1000 where the profile names one). The profile says how
positions are scaled (the CiA 402 factor group 0x6091/0x6092 with the actuator's lead, or the
drive's fixed counts per metre, or a manufacturer object), the drive model's own limits, how
the encoder is made absolute (absolute, or incremental: homing in mode 6), and which
manufacturer-specific objects (0x2000-0x5FFF) the model has and what each carries. The master
writes a manufacturer object only when the matching profile names it.

The shipped profiles are ``drive_profiles.toml`` (package data): the standard-only simulated
drive and the project's own drive with its vendor objects. ``hil.drive_profiles`` adds a file
of the same shape; its profiles come first, so a file can replace a shipped one::

    [[profile]]
    name = "my-servo"
    vendor_id = 0x0000029C
    product_code = 0x00031234
    scaling = "factor-group"
    lead = "10 mm"
    gear = [1, 1]
    encoder = "incremental"
    homing_method = 17
    homing_switch_speed = "50 mm/s"
    homing_zero_speed = "5 mm/s"
    homing_acceleration = "1 m/s^2"

The keys (``PROFILE_KEYS``) are documented in docs/files.md, "Drive profile file".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from hexapod.models.exceptions import InputError
from hexapod.models.fileio import read_toml
from hexapod.models.schema import Key, Table, in_file, read_table

__all__ = ["DriveProfile", "PROFILE_FILE_KEYS", "PROFILE_KEYS", "VENDOR_QUANTITIES", "load_profiles", "match_profile",
           "shipped_profiles_path"]

SCALINGS = ("factor-group", "counts", "vendor")
ON_THE_SPOT = (35, 37)
"""Homing methods that do not move the axis (on the current position)."""
ENCODERS = ("absolute", "incremental")

VENDOR_QUANTITIES: dict[str, str] = {
    "position_scale": "position scale, whole pm per count (UNSIGNED32); the drive's position unit",
    "quick_stop_jerk": "jerk of the drive's quick-stop ramp, m/s^3 (REAL32)",
    "setpoint_timeout": "drive cycles without an RPDO before the drive faults (UNSIGNED16)",
    "sample_sync": "SYNC counter of the sample, mapped into the TPDOs (the `vendor` PDO mapping)",
}
"""What a manufacturer object named by a profile may carry: the quantity -> its meaning."""

_INDEX = Key("int", lo=0x2000, hi=0x5FFF)
PROFILE_KEYS: dict[str, Key | Table] = {
    "name": Key("str", required=True),
    "vendor_id": Key("int", lo=0, hi=2**32 - 1, required=True),
    "product_code": Key("int", lo=0, hi=2**32 - 1, required=True),
    "device_type": Key("int", lo=0, hi=2**32 - 1),
    "scaling": Key("choice", choices=SCALINGS, required=True),
    "lead": Key("length", "m", lo=0.0, lo_open=True, hi=10.0),
    "gear": Key("int", lo=1, hi=2**32 - 1, length=2),
    "counts_per_metre": Key("int", lo=1, hi=10**12),
    "peak_force": Key("force", "N", lo=0.0, lo_open=True, hi=4e6),
    "max_speed": Key("velocity", "m/s", lo=0.0, lo_open=True, hi=100.0),
    "encoder": Key("choice", choices=ENCODERS),
    "homing_method": Key("int", lo=-128, hi=127),
    "homing_switch_speed": Key("velocity", "m/s", lo=0.0, lo_open=True, hi=100.0),
    "homing_zero_speed": Key("velocity", "m/s", lo=0.0, lo_open=True, hi=100.0),
    "homing_acceleration": Key("acceleration", "m/s^2", lo=0.0, lo_open=True, hi=1e4),
    "vendor": Table({name: _INDEX for name in VENDOR_QUANTITIES}),
}
"""The keys of one ``[[profile]]`` table."""
PROFILE_FILE_KEYS: dict[str, Key | Table] = {"profile": Table(PROFILE_KEYS, required=True, many=True)}
"""Every key of a drive profile file (docs/files.md)."""


@dataclass(frozen=True)
class DriveProfile:
    """One drive model (SI units; module docstring)."""

    name: str
    vendor_id: int
    product_code: int
    scaling: str
    device_type: int | None = None
    lead: float | None = None
    """Feed per revolution of the drive's output shaft, m (factor group)."""
    gear: tuple[int, int] = (1, 1)
    """Gear ratio 0x6091: motor revolutions per shaft revolutions."""
    counts_per_metre: int | None = None
    """The drive's fixed position unit (``scaling = "counts"``): counts per metre."""
    peak_force: float | None = None
    """The drive model's peak force, N: 0x6072 is written as the smaller of it and the machine's limit."""
    max_speed: float | None = None
    """The drive model's top actuator speed, m/s: 0x6080 as the smaller of it and the machine's limit."""
    encoder: str = "absolute"
    """``absolute``: 0x6064 is valid after boot; ``incremental``: the master homes (mode 6) first."""
    homing_method: int = 37
    """0x6098 for an incremental encoder (37: homing on the current position; 17/18: on the
    negative/positive limit switch, CiA 402)."""
    homing_switch_speed: float | None = None
    """0x6099:1, speed during the search for the switch, m/s (a method that moves needs it)."""
    homing_zero_speed: float | None = None
    """0x6099:2, speed during the search for zero (leaving the switch for its edge), m/s."""
    homing_acceleration: float | None = None
    """0x609A, homing acceleration, m/s^2."""
    vendor: dict[str, int] = field(default_factory=dict)
    """Quantity (:data:`VENDOR_QUANTITIES`) -> the manufacturer object that carries it."""
    source: str = ""
    """The file the profile came from."""

    def describe(self) -> str:
        return f"drive profile {self.name!r} (vendor id 0x{self.vendor_id:08X}, product code 0x{self.product_code:08X}, {self.source})"

    def matches(self, vendor_id: int, product_code: int) -> bool:
        return self.vendor_id == vendor_id and self.product_code == product_code


def shipped_profiles_path() -> Path:
    """The profiles shipped with the package."""
    return Path(str(resources.files("hexapod.hil").joinpath("drive_profiles.toml")))


def _profile(values: dict[str, Any], where: str, source: str) -> DriveProfile:
    vendor = read_table(values.pop("vendor", {}), PROFILE_KEYS["vendor"].keys, f"{where}.vendor", read=_read)
    p = DriveProfile(source=source, vendor=vendor, **values)
    if p.scaling == "factor-group" and p.lead is None:
        raise InputError(f"{where}.lead: missing; scaling = 'factor-group' needs the feed per shaft revolution")
    if p.scaling == "counts" and p.counts_per_metre is None:
        raise InputError(f"{where}.counts_per_metre: missing; scaling = 'counts' needs the drive's counts per metre")
    if p.scaling == "vendor" and "position_scale" not in vendor:
        raise InputError(f"{where}.vendor.position_scale: missing; scaling = 'vendor' needs the object that carries it")
    if p.homing_method not in ON_THE_SPOT:
        for name in ("homing_switch_speed", "homing_zero_speed", "homing_acceleration"):
            if getattr(p, name) is None:
                raise InputError(f"{where}.{name}: missing; homing_method = {p.homing_method} moves the axis "
                                 f"(0x6099/0x609A), expected its speeds and acceleration")
    used: dict[int, str] = {}
    for name, index in vendor.items():
        if index in used:
            raise InputError(f"{where}.vendor.{name} = 0x{index:04X}: also {where}.vendor.{used[index]}; expected one object per quantity")
        used[index] = name
    return p


def load_profiles(path: str | Path | None = None) -> list[DriveProfile]:
    """The profiles of ``path`` (a drive profile file), then the shipped ones. Errors name the
    file, the profile's position and the key."""
    out: list[DriveProfile] = []
    for file in ([] if path is None else [Path(path)]) + [shipped_profiles_path()]:
        data = read_toml(file)
        with in_file(file):
            top = read_table(data, PROFILE_FILE_KEYS)
            seen: dict[tuple[int, int], str] = {}
            for i, raw in enumerate(top["profile"]):
                where = f"profile[{i}]"
                p = _profile(read_table(raw, PROFILE_KEYS, where, read=_read), where, file.name)
                key = (p.vendor_id, p.product_code)
                if key in seen:
                    raise InputError(f"{where}.product_code = 0x{p.product_code:08X}: the identity of profile {seen[key]!r} too")
                seen[key] = p.name
                out.append(p)
    return out


def _read(name: str, key: Key, raw: Any) -> Any:
    """Indices of manufacturer objects may be written "0x2100" as well as 0x2100."""
    if isinstance(raw, str) and key.kind == "int":
        try:
            raw = int(raw, 0)
        except ValueError:
            raise InputError(f"{name} = {raw!r}: expected a whole number (0x2100 or \"0x2100\")") from None
    return key.read(name, raw)


def match_profile(profiles: list[DriveProfile], vendor_id: int, product_code: int) -> DriveProfile | None:
    """The first profile for this identity, None if there is none."""
    return next((p for p in profiles if p.matches(vendor_id, product_code)), None)
