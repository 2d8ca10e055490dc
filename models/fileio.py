"""File handling shared by every package: TOML input (:func:`read_toml`, the one reader) and atomic output.

Output files are written to a temporary name in the same folder and renamed into place, so a
failure never leaves half a file and never destroys the previous one.
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .exceptions import InputError


def read_toml(path: str | Path, *_old: object) -> dict[str, Any]:
    """The one reader of input files: a TOML document in UTF-8 (a byte-order mark is accepted).

    A file that is missing, a folder, not UTF-8 or not TOML raises :class:`InputError` with one
    line ``file: why``. (Extra positional arguments, the description and error class of the
    former signature, are ignored.)
    """
    name = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as err:
        raise InputError(f"{name}: cannot be read ({err.strerror or err})", file=name) from err
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise InputError(f"{name}: not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start})", file=name) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{name}: not valid TOML ({err})", file=name) from None


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp_path)`` and move the result to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))
