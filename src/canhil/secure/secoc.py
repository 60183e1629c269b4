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
an attacker without the key is discarded before any use. Failures are counted by kind.

The CMAC is the ``cryptography`` package's; only the framing, truncation and freshness logic are written here.
"""

from __future__ import annotations

import hmac
from collections import Counter

from canhil.errors import InputError, SecOCError
from canhil.record import Frozen
from canhil.secure.keys import Key

# Why a frame was discarded: too short to hold FV and MAC; candidate freshness beyond the acceptance window;
# MAC wrong; MAC right for an older freshness value than the last accepted (a replayed or reordered frame).
FAILURE_KINDS = ("length", "window", "mac", "stale")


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

    def __init__(
        self, data_id: int, key: Key, profile: SecOCProfile = PROFILE_1, *, last: int = 0, pdu_length: int | None = None
    ) -> None:
        super().__init__(data_id, key, profile)
        self.last = last  # last accepted freshness value
        self.pdu_length = pdu_length  # when given, a secured PDU of any other length is refused
        self.accepted = 0
        self.failures: Counter[str] = Counter({kind: 0 for kind in FAILURE_KINDS})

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
        p = self.profile
        trailer = p.trailer_bytes
        if len(secured) <= trailer or (self.pdu_length is not None and len(secured) != self.pdu_length + trailer):
            self.failures["length"] += 1
            return None
        cut = len(secured) - p.mac_bits // 8
        pdu, low, mac = secured[: len(secured) - trailer], secured[len(secured) - trailer : cut], secured[cut:]
        first = self.candidate(int.from_bytes(low, "big"))
        step = 1 << p.fv_bits
        limit = min(self.last + p.window, p.counter_max)
        fresh = next((c for c in range(first, limit + 1, step) if hmac.compare_digest(self._mac(pdu, c), mac)), None)
        if fresh is None:
            older = first - step  # an authentic frame re-sent within the last 2^fv_bits verifies here
            stale = older >= 0 and hmac.compare_digest(self._mac(pdu, older), mac)
            self.failures["stale" if stale else "mac" if first <= limit else "window"] += 1
            return None
        self.last = fresh
        self.accepted += 1
        return bytes(pdu)
