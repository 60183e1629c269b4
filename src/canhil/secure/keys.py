"""Symmetric keys per message from a key file, kept out of every printable form.

The key file is TOML, one AES-128 key per message name, as 32 hex digits::

    LCC_Command = "2b7e151628aed2a6abf7158809cf4f3c"

Keys never live in the DBC. Errors name the file and the message, never the key or the text around it (a TOML
syntax error is reported by line and column only), and :class:`Key` prints as ``Key(<redacted>)`` so that a
key that reaches a log, a summary or a traceback by accident shows nothing.
"""

from __future__ import annotations

import re
from pathlib import Path

from canhil.errors import FileAccessError, ParseError, SecOCError

KEY_BYTES = 16  # AES-128
_HEX = re.compile(r"[0-9A-Fa-f]*")
_WHERE = re.compile(r"\(at line (\d+), column (\d+)\)")


class Key:
    """A secret key: the bytes are reachable only through :attr:`secret`."""

    __slots__ = ("_secret",)

    def __init__(self, secret: bytes) -> None:
        if len(secret) != KEY_BYTES:
            raise ValueError(f"an AES-128 key is {KEY_BYTES} bytes, got {len(secret)}")
        self._secret = bytes(secret)

    @property
    def secret(self) -> bytes:
        return self._secret

    def __repr__(self) -> str:
        return "Key(<redacted>)"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Key) and other._secret == self._secret

    def __hash__(self) -> int:
        return hash(self._secret)


def load_keys(path: str | Path) -> dict[str, Key]:
    """Message name → key, from a TOML key file; one-line errors that name the file, never the key."""
    path = Path(path)
    # Read by hand, not with canhil.files.read_text: its UTF-8 error quotes the offending byte, which here may
    # be a byte of a key, and no message about a key file may show any of it.
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileAccessError(f"{path}: key file not found") from None
    except OSError as exc:
        raise FileAccessError(f"{path}: cannot read key file ({exc.strerror})") from None
    import tomllib  # here, not at the top: every ECU command imports this module, few read a key file

    try:
        table = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ParseError("key file is not UTF-8 text", path=path) from None
    except tomllib.TOMLDecodeError as exc:
        where = _WHERE.search(str(exc))  # the position only: the message may quote the text (a key)
        at = f" at line {where[1]}, column {where[2]}" if where else ""
        raise ParseError(f"key file is not valid TOML{at}", path=path) from None
    if not table:
        raise ParseError("key file holds no keys", path=path)
    keys = {}
    for name, value in table.items():
        if not isinstance(value, str):
            raise ParseError(f"key for {name!r} must be a string of {2 * KEY_BYTES} hex digits", path=path)
        text = value.strip()
        if not _HEX.fullmatch(text) or len(text) % 2:
            raise ParseError(f"key for {name!r} is not hex digits", path=path)
        if len(text) != 2 * KEY_BYTES:
            raise ParseError(
                f"key for {name!r} is {len(text) // 2} bytes, AES-128 needs {KEY_BYTES} ({2 * KEY_BYTES} hex digits)",
                path=path,
            )
        keys[name] = Key(bytes.fromhex(text))
    return keys


def key_for(path: str | Path, message: str) -> Key:
    """The key of one message from a key file; a file without it is a one-line error naming file and message."""
    keys = load_keys(path)
    if message not in keys:
        raise SecOCError(f"{path}: no key for {message}")
    return keys[message]
