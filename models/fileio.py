"""File handling shared by every package: TOML input and atomic output.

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


def read_toml(path: str | Path, what: str, error: type[InputError]) -> dict[str, Any]:
    """Parse a TOML file; ``error`` names ``what`` and the file when it cannot be read or parsed."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise error(f"{what} {str(path)!r}: cannot be read ({err.strerror})") from err
    except tomllib.TOMLDecodeError as err:
        raise error(f"{what} {str(path)!r}: not valid TOML ({err})") from err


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
