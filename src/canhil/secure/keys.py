"""Symmetric keys per message from a key file, kept out of every printable form.

The key file is TOML, one AES-128 key per message name, as 32 hex digits::

    LCC_Command = "2b7e151628aed2a6abf7158809cf4f3c"

Keys never live in the DBC. Errors name the file and the message, never the key or the text around it: a TOML
syntax error is reported by line and column only, and an entry whose name could itself be a key (a key
written on the name side, ``2b7e... = "LCC_Command"``) by its line, not its name. :class:`Key` prints as
``Key(<redacted>)`` so that a key that reaches a log, a summary or a traceback by accident shows nothing.
The file is read once (:func:`canhil.files.read_file`: a regular file of at most :data:`MAX_KEY_FILE_BYTES`),
and :attr:`KeyFile.exposed` says when others than its owner may read it, which ssh refuses for its keys.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

from canhil.errors import ParseError, SecOCError
from canhil.files import read_file

KEY_BYTES = 16  # AES-128
_HEX = re.compile(r"[0-9A-Fa-f]*")
_WHERE = re.compile(r"\(at line (\d+), column (\d+)\)")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # a DBC message name (a C identifier)
_NOT_HEX = re.compile(r"[G-Zg-z]")
_HEX_RUN = re.compile(r"[0-9A-Fa-f]{8}")  # a fragment of a key: 4 of its 16 bytes
MAX_KEY_FILE_BYTES = 64 << 10  # thousands of keys; anything larger is the wrong file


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


class KeyFile(NamedTuple):
    """The keys of a key file, by message name, and what the file's permissions were when it was read."""

    path: Path
    keys: Mapping[str, Key]
    mode: int = 0o600  # permission bits of the file (0o600 for keys made in memory)

    @property
    def exposed(self) -> bool:
        """Whether users other than the owner could read or change the file (ssh's test for a private key)."""
        return bool(self.mode & 0o077)

    def exposure(self) -> str | None:
        """One line saying that the file is exposed, and what to do; None when it is private."""
        if not self.exposed:
            return None
        return (f"key file {self.path} is accessible by other users (mode {self.mode:04o}): whoever can read it "
                f"can forge secured frames; make it private (chmod 600 {self.path})")

    def key(self, message: str) -> Key:
        """The key of one message; a file without it is a one-line error naming file and message."""
        if message not in self.keys:
            raise SecOCError(f"{self.path}: no key for {message}")
        return self.keys[message]

    def __repr__(self) -> str:  # the names may be keys written on the wrong side: count them only
        return f"KeyFile({str(self.path)!r}, {len(self.keys)} keys)"


def load_key_file(path: str | Path) -> KeyFile:
    """The keys of a TOML key file; one-line errors that name the file, never a key."""
    path = Path(path)
    # canhil.files.read_file's errors name the file and what it is, never its bytes; decoded here, not with
    # read_text, whose UTF-8 error quotes the offending byte, which here may be a byte of a key
    raw, mode = read_file(path, "key file", limit=MAX_KEY_FILE_BYTES)
    import tomllib  # here, not at the top: every ECU command imports this module, few read a key file

    try:
        text = raw.decode("utf-8")
        table = tomllib.loads(text)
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
            raise ParseError(f"{_entry(name, text)} must be a string of {2 * KEY_BYTES} hex digits", path=path)
        digits = value.strip()
        if not _HEX.fullmatch(digits) or len(digits) % 2:
            raise ParseError(f"{_entry(name, text)} is not hex digits", path=path)
        if len(digits) != 2 * KEY_BYTES:
            raise ParseError(f"{_entry(name, text)} is {len(digits) // 2} bytes, AES-128 needs {KEY_BYTES} "
                             f"({2 * KEY_BYTES} hex digits)", path=path)
        keys[name] = Key(bytes.fromhex(digits))
    return KeyFile(path, keys, mode)


def _entry(name: str, text: str) -> str:
    """How a message names an entry: by its name when that is a message name that no key could be (a C
    identifier with a letter beyond F and no run of 8 hex digits), else by its line, so that a key written as
    the name, or into it, is never shown."""
    if _NAME.fullmatch(name) and _NOT_HEX.search(name) and not _HEX_RUN.search(name):
        return f"key for {name!r}"
    for number, line in enumerate(text.splitlines(), 1):
        head = line.split("=", 1)[0].strip().strip("[]").strip().strip("\"'")
        if head == name:
            return f"the entry on line {number} (its name is not a message name)"
    return "an entry whose name is not a message name"


def load_keys(path: str | Path) -> dict[str, Key]:
    """Message name → key, from a TOML key file (see :func:`load_key_file`)."""
    return dict(load_key_file(path).keys)
