"""MAVLink 2 signing key files (pure).

A key file holds the 32-byte secret either raw (exactly 32 bytes) or as 64 hex digits
(surrounding whitespace ignored). Anything else is refused with a clear message.
"""

from __future__ import annotations

import os
import pathlib
import string


class SigningKeyError(ValueError):
    """The key file (``link.signing_key``) cannot be read or is not a key; the message
    names the setting and the file."""


def load_signing_key(path: str | os.PathLike) -> bytes:
    """Read a 32-byte MAVLink 2 signing key (raw or hex) from ``path``.

    Raises
    ------
    SigningKeyError
        Unreadable (missing, a directory, no permission) or not 32 bytes / 64 hex digits.
    """
    try:
        data = pathlib.Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"link.signing_key: cannot read {os.fspath(path)!r} "
                              f"({exc.strerror})") from None
    text = data.strip()
    if len(text) == 64 and all(chr(b) in string.hexdigits for b in text):
        return bytes.fromhex(text.decode("ascii"))
    if len(data) == 32:
        return data
    raise SigningKeyError(
        f"link.signing_key: the file {os.fspath(path)!r} is not a key: expected 32 raw bytes "
        f"or 64 hex digits, got {len(data)} bytes"
    )
