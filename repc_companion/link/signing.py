"""MAVLink 2 signing key files (pure).

A key file holds the 32-byte secret either raw (exactly 32 bytes) or as 64 hex digits
(surrounding whitespace ignored). Anything else is refused with a clear message.
"""

from __future__ import annotations

import os
import pathlib
import string


def load_signing_key(path: str | os.PathLike) -> bytes:
    """Read a 32-byte MAVLink 2 signing key (raw or hex) from ``path``."""
    data = pathlib.Path(path).read_bytes()
    text = data.strip()
    if len(text) == 64 and all(chr(b) in string.hexdigits for b in text):
        return bytes.fromhex(text.decode("ascii"))
    if len(data) == 32:
        return data
    raise ValueError(
        f"signing key file {os.fspath(path)!r}: expected 32 raw bytes or 64 hex digits, "
        f"got {len(data)} bytes"
    )
