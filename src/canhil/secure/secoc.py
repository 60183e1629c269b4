"""AUTOSAR SecOC: a truncated AES-128-CMAC authenticator and a truncated freshness value on a PDU.

Secured PDU = authentic PDU ‖ truncated freshness value (its ``fv_bits`` least significant bits) ‖ truncated
MAC (the ``mac_bits`` most significant bits of the CMAC). The CMAC covers

    Data ID (16 bits, big-endian) ‖ authentic PDU ‖ full freshness value (``counter_bits``, big-endian)

The receiver rebuilds the full freshness value from its last accepted value L and the received low bits: the
first candidate is the smallest value above L with those low bits, in (L, L + 2^fv_bits]. If its MAC does not
verify, the candidates one, two, ... epochs (2^fv_bits) further up are tried while they stay within ``window``
of L, so the receiver resynchronises after a long outage (frames lost while the sender kept counting, e.g. a
bus-off attack); each extra candidate is one more chance for a guessed MAC, so ``window`` is a security
parameter. Only a verifying candidate is accepted and only then becomes L: an old frame (replay) or a frame from
an attacker without the key is discarded before any use. Failures are counted by kind; a frame that fails is
"stale" when it is a byte-for-byte copy of one of the last :data:`REPLAY_MEMORY` accepted frames (a replay, however
old within that memory) or verifies at the epoch just below the first candidate (a reordered frame).

A receiver that joins a stream already running (the trace review of a log captured mid-run) does not know L:
:class:`JoiningReceiver` learns it from the first frames, as described there.

The CMAC is the ``cryptography`` package's; only the framing, truncation and freshness logic are written here.
"""

from __future__ import annotations

import hmac
from collections import Counter
from typing import ClassVar

from canhil.errors import InputError, SecOCError
from canhil.record import Frozen
from canhil.secure.keys import Key

# Why a frame was discarded: too short to hold FV and MAC; candidate freshness beyond the acceptance window;
# MAC wrong; a copy of a frame accepted before, or MAC right for an older freshness value (replayed, reordered).
FAILURE_KINDS = ("length", "window", "mac", "stale")
REPLAY_MEMORY = 1 << 14  # accepted frames remembered to tell a replay (164 s of commands at 100 per second)


def _cmac_classes() -> tuple[type, type]:
    """cryptography's AES and CMAC, imported on first use: its native bindings were a tenth of the start-up of
    every run that imports this module, and only runs with --secoc compute a MAC. A sender or receiver
    imports them when it is made, so that a real-time ECU does not stall at its first secured frame."""
    from cryptography.hazmat.primitives.ciphers.algorithms import AES
    from cryptography.hazmat.primitives.cmac import CMAC

    return AES, CMAC


def aes_cmac(key: bytes, message: bytes) -> bytes:
    """AES-CMAC (RFC 4493), all 16 bytes."""
    aes, cmac = _cmac_classes()
    mac = cmac(aes(key))
    mac.update(message)
    return mac.finalize()


class SecOCProfile(Frozen):
    """Sizes of the secured PDU's trailer and the receiver's acceptance window.

    The default is AUTOSAR's "24Bit-CMAC-8Bit-FV" profile (SecOC profile 1) with a 32-bit freshness counter.
    """

    __slots__ = _fields = ("mac_bits", "fv_bits", "counter_bits", "window")
    mac_bits: int
    fv_bits: int
    counter_bits: int
    window: int  # accept a value at most this far above the last accepted one (frames lost in between)

    def __init__(self, mac_bits: int = 24, fv_bits: int = 8, counter_bits: int = 32, window: int = 1024) -> None:
        if mac_bits % 8 or not 8 <= mac_bits <= 128:
            raise InputError(f"SecOC MAC length must be 8..128 bits in whole bytes, got {mac_bits}")
        if fv_bits % 8 or not 0 < fv_bits <= counter_bits:
            raise InputError(f"SecOC truncated freshness must be whole bytes within the counter, got {fv_bits}")
        if counter_bits % 8 or not 8 <= counter_bits <= 64:
            raise InputError(f"SecOC freshness counter must be 8..64 bits in whole bytes, got {counter_bits}")
        if not 1 <= window <= 16 << fv_bits:
            raise InputError(f"SecOC acceptance window must be 1..{16 << fv_bits}, got {window}")
        self._assign(locals())

    @property
    def trailer_bytes(self) -> int:
        """Bytes SecOC adds to each PDU (truncated freshness value and MAC)."""
        return (self.fv_bits + self.mac_bits) // 8

    @property
    def counter_max(self) -> int:
        return (1 << self.counter_bits) - 1


PROFILE_1 = SecOCProfile()  # AUTOSAR "24Bit-CMAC-8Bit-FV"


class _Authenticator:
    def __init__(self, data_id: int, key: Key, profile: SecOCProfile) -> None:
        if not 0 <= data_id <= 0xFFFF:
            raise InputError(f"SecOC Data ID must be 0..65535, got {data_id}")
        if not isinstance(key, Key):
            raise InputError("SecOC needs a Key from a key file")
        self.data_id = data_id
        self.profile = profile
        self._key = key
        self._prefix = data_id.to_bytes(2, "big")
        _cmac_classes()  # now, while the ECU is built (see there)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(data_id=0x{self.data_id:04X}, {self.profile})"

    def _mac(self, pdu: bytes, freshness: int) -> bytes:
        fv = freshness.to_bytes(self.profile.counter_bits // 8, "big")
        return aes_cmac(self._key.secret, self._prefix + pdu + fv)[: self.profile.mac_bits // 8]


class SecOCSender(_Authenticator):
    """Appends freshness and authenticator; the counter counts every PDU sent (starts after ``start``)."""

    def __init__(self, data_id: int, key: Key, profile: SecOCProfile = PROFILE_1, *, start: int = 0) -> None:
        super().__init__(data_id, key, profile)
        if not 0 <= start <= profile.counter_max:
            raise InputError(f"SecOC freshness start must be 0..{profile.counter_max}, got {start}")
        self.freshness = start  # the last value used

    def protect(self, pdu: bytes) -> bytes:
        """The secured PDU for ``pdu`` with the next freshness value."""
        if self.freshness >= self.profile.counter_max:
            raise SecOCError(f"SecOC freshness counter of Data ID 0x{self.data_id:04X} exhausted: a new key is needed")
        self.freshness += 1
        return self.secure(pdu, self.freshness)

    def secure(self, pdu: bytes, freshness: int) -> bytes:
        """The secured PDU for ``pdu`` at a given freshness value (changes no state)."""
        p = self.profile
        low = (freshness & ((1 << p.fv_bits) - 1)).to_bytes(p.fv_bits // 8, "big")
        return bytes(pdu) + low + self._mac(bytes(pdu), freshness)


class SecOCReceiver(_Authenticator):
    """Verifies secured PDUs; :meth:`verify` returns the authentic PDU only for a fresh, authentic one."""

    kinds: ClassVar[tuple[str, ...]] = FAILURE_KINDS

    def __init__(
        self, data_id: int, key: Key, profile: SecOCProfile = PROFILE_1, *, last: int = 0, pdu_length: int | None = None
    ) -> None:
        super().__init__(data_id, key, profile)
        self.last = last  # last accepted freshness value
        self.pdu_length = pdu_length  # when given, a secured PDU of any other length is refused
        self.accepted = 0
        self.failures: Counter[str] = Counter({kind: 0 for kind in self.kinds})
        self._seen: dict[bytes, None] = {}  # the last REPLAY_MEMORY accepted secured PDUs, oldest first

    @property
    def rejected(self) -> int:
        return sum(self.failures.values())

    def candidate(self, low: int) -> int:
        """The smallest full freshness value above the last accepted one whose low bits are ``low``."""
        step = 1 << self.profile.fv_bits
        value = (self.last & ~(step - 1)) | low
        return value if value > self.last else value + step

    def verify(self, secured: bytes) -> bytes | None:
        """The authentic PDU if ``secured`` is fresh and authentic, else None (and the failure is counted)."""
        fresh, failure = self._check(secured)
        if fresh is None:
            self.failures[failure] += 1
            return None
        return self._accept(secured, fresh)

    def _split(self, secured: bytes) -> tuple[bytes, int, bytes] | None:
        """(authentic PDU, received low freshness bits, truncated MAC); None if the length is wrong."""
        p = self.profile
        trailer = p.trailer_bytes
        if len(secured) <= trailer or (self.pdu_length is not None and len(secured) != self.pdu_length + trailer):
            return None
        cut = len(secured) - p.mac_bits // 8
        return secured[: len(secured) - trailer], int.from_bytes(secured[len(secured) - trailer : cut], "big"), \
            secured[cut:]

    def _check(self, secured: bytes) -> tuple[int | None, str]:
        """(the full freshness value ``secured`` verifies at, newer than the last accepted and within the
        window, or None and why not). Changes no state."""
        parts = self._split(secured)
        if parts is None:
            return None, "length"
        pdu, low, mac = parts
        p = self.profile
        first = self.candidate(low)
        step = 1 << p.fv_bits
        limit = min(self.last + p.window, p.counter_max)
        fresh = next((c for c in range(first, limit + 1, step) if hmac.compare_digest(self._mac(pdu, c), mac)), None)
        if fresh is not None:
            return fresh, ""
        if bytes(secured) in self._seen:
            return None, "stale"  # a copy of a frame accepted before: a replay
        older = first - step  # an authentic frame never accepted, re-sent within the last 2^fv_bits
        stale = older >= 0 and hmac.compare_digest(self._mac(pdu, older), mac)
        return None, "stale" if stale else "mac" if first <= limit else "window"

    def _accept(self, secured: bytes, fresh: int) -> bytes:
        self.last = fresh
        self.accepted += 1
        seen = self._seen
        seen[bytes(secured)] = None
        if len(seen) > REPLAY_MEMORY:
            del seen[next(iter(seen))]
        return bytes(secured[: len(secured) - self.profile.trailer_bytes])


SYNC_LIMIT = 1 << 20  # full freshness values a joining receiver searches (2.9 h of commands at 100 per second)
SYNC_SEARCHES = 64  # frames it searches before it gives up (each search costs SYNC_LIMIT >> fv_bits CMACs)


class JoiningReceiver(SecOCReceiver):
    """A receiver that joins a stream without the sender's freshness value: the review of a log that starts
    mid-run, where a receiver starting at 0 would reject every frame beyond its window as a MAC failure.

    How it synchronises. Until it is synchronised, a frame is checked as any receiver checks it, from each
    *tentative* value in turn; the first frame that verifies so, newer than one of them and within the window,
    synchronises the receiver and is accepted: from then on it is a :class:`SecOCReceiver`, exactly as
    strict. A frame that does not verify so is searched: its MAC is tried at every full value up to
    :data:`SYNC_LIMIT` with its low bits, lowest first (SYNC_LIMIT >> fv_bits CMACs at most); a value that
    verifies becomes one more tentative value. No frame is used before the receiver is synchronised (each is
    counted as ``unsynchronised``, the first frame of a log from the start of a run too), so it trusts a
    freshness value only once two frames have verified in sequence, and an old frame replayed at the start
    of the log, which verifies at its own old value, does not capture it.

    What an attacker gains. To have a forged frame accepted at synchronisation it must forge two: one that
    verifies at one of the searched values (at most 2^12 values for a 24-bit MAC: a chance of 2^-12) and one
    that verifies within the window above it (4 candidates: 2^-22), 2^-34 in all, and only among the first
    frames of the log. A genuine frame confirming a forged tentative value is accepted at its own, true
    value. What it can do is deny synchronisation: forged frames that fill the first :data:`SYNC_SEARCHES`
    searches leave every later frame ``unsynchronised``, which the review reports; it never counts them as
    authentic. A receiver on the bus (the vehicle ECU) starts synchronised and does none of this.
    """

    kinds: ClassVar[tuple[str, ...]] = (*FAILURE_KINDS, "unsynchronised")

    def __init__(self, data_id: int, key: Key, profile: SecOCProfile = PROFILE_1, *,
                 pdu_length: int | None = None, sync_limit: int = SYNC_LIMIT) -> None:
        super().__init__(data_id, key, profile, pdu_length=pdu_length)
        self.sync_limit = min(sync_limit, profile.counter_max)
        self.synchronised = False
        self.synchronised_at: int | None = None  # the freshness value of the frame it synchronised on
        self.searches = 0
        self._tentative: list[int] = []

    def verify(self, secured: bytes) -> bytes | None:
        if self.synchronised:
            return super().verify(secured)
        if self._split(secured) is None:
            self.failures["length"] += 1
            return None
        for last in self._tentative:
            self.last = last
            fresh, _ = self._check(secured)
            if fresh is not None:
                self.synchronised, self.synchronised_at = True, fresh
                self._tentative = []
                return self._accept(secured, fresh)
        if self.searches < SYNC_SEARCHES:
            self.searches += 1
            found = self._search(secured)
            if found is not None:
                self._tentative.append(found)
                self._seen[bytes(secured)] = None  # authentic: a copy of it later is a replay
        self.failures["unsynchronised"] += 1
        return None

    def _search(self, secured: bytes) -> int | None:
        """The smallest full freshness value up to the sync limit at which ``secured`` verifies."""
        parts = self._split(secured)
        assert parts is not None
        pdu, low, mac = parts
        step = 1 << self.profile.fv_bits
        return next((c for c in range(low, self.sync_limit + 1, step) if hmac.compare_digest(self._mac(pdu, c), mac)),
                    None)
