"""Reading and writing the calibration records' TOML files (sensor, subject, fk error model).

One reader, so a syntax error is reported the same way for every record (naming the file),
and one writer, so every record is written atomically (``jaxmocap._atomic``: a crash leaves
the old record or the new one, never half of one). The callers validate the
dictionary before writing: a record that could not be read back is never written.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from .._atomic import atomic_write_bytes

__all__ = ["read_toml", "write_toml"]


def read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML table of ``path``; ``ValueError`` naming the file where it is not valid TOML."""
    path = Path(path)
    with path.open("rb") as f:
        try:
            return tomllib.load(f)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: not valid TOML ({err})") from None


def write_toml(path: str | Path, table: dict[str, Any]) -> Path:
    """Write ``table`` to ``path`` atomically (floats in full precision, ``tomli_w``)."""
    import tomli_w

    path = Path(path)
    atomic_write_bytes(path, tomli_w.dumps(table).encode())
    return path
