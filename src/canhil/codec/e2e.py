"""AUTOSAR E2E Profile 1: CRC-8 over Data ID and payload, 4-bit alive counter, and the receiver's check.

Layout used by every protected canhil message (AUTOSAR's default P1 layout): ``Crc`` is byte 0, the alive
counter is the low nibble of byte 1, the CRC covers the Data ID (mode "both": low byte, then high byte)
followed by the payload without the CRC byte.

Written by hand because no maintained Python package implements E2E Profile 1 with its receiver state machine;
the CRC itself is a 256-entry table, which is all a CRC-8 needs.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Callable

from canhil.errors import InputError

CRC_BYTE = 0
COUNTER_BYTE = 1
COUNTER_MAX = 14  # P1 counts 0..14; 15 is never sent
COUNTER_MODULO = COUNTER_MAX + 1

_POLY = 0x1D


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return tuple(out)


_TABLE = _table()
CRC8_TABLE = bytes(_TABLE)  # for compiled code that walks the same table (canhil._tracecore)


def _crc8_raw(data: bytes, register: int) -> int:
    table = _TABLE
    for b in data:
        register = table[register ^ b]
    return register


def crc8_sae_j1850(data: bytes, crc: int = 0x00) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final XOR 0xFF; "123456789" → 0x4B), chainable.

    ``crc`` is the result of the previous chunk (0x00 for the first), as AUTOSAR's ``Crc_CalculateCRC8`` takes
    its start value: ``crc8_sae_j1850(b, crc8_sae_j1850(a)) == crc8_sae_j1850(a + b)``.
    """
    return _crc8_raw(data, crc ^ 0xFF) ^ 0xFF


def p1_crc(data_id: int, payload_without_crc: bytes) -> int:
    """E2E Profile 1 CRC, Data ID mode "both": J1850 polynomial, start 0x00, no final XOR.

    AUTOSAR obtains this by calling ``Crc_CalculateCRC8`` with start value 0xFF and XOR-ing the result with
    0xFF, which cancels the library's own init/final XOR; :func:`crc8_sae_j1850` with ``crc=0xFF`` does so.
    """
    if not 0 <= data_id <= 0xFFFF:
        raise InputError(f"E2E Data ID must be 0..65535, got {data_id}")
    register = _TABLE[data_id & 0xFF]  # register starts at 0: table[0 ^ low byte]
    register = _TABLE[register ^ (data_id >> 8)]
    return _crc8_raw(payload_without_crc, register)


def protect(data_id: int, payload: bytearray, counter: int) -> None:
    """Write ``counter`` into the low nibble of byte 1 and the CRC into byte 0 (in place)."""
    payload[COUNTER_BYTE] = (payload[COUNTER_BYTE] & 0xF0) | (counter & 0x0F)
    payload[CRC_BYTE] = p1_crc(data_id, bytes(payload[1:]))


def crc_ok(data_id: int, payload: bytes) -> bool:
    return len(payload) > 1 and payload[CRC_BYTE] == p1_crc(data_id, payload[1:])


def crc_checker(data_id: int) -> Callable[[bytes], bool]:
    """``crc_ok`` for one Data ID with the Data ID bytes already folded in (receivers check every frame)."""
    register = p1_crc(data_id, b"")

    def check(payload: bytes, _raw: Callable[[bytes, int], int] = _crc8_raw) -> bool:
        return len(payload) > 1 and payload[0] == _raw(payload[1:], register)

    return check


class E2EStatus(enum.Enum):
    """Result of checking one received frame (AUTOSAR ``E2E_P01CheckStatusType``, plus WRONG_LENGTH)."""

    OK = "OK"
    OK_SOME_LOST = "OK_SOME_LOST"  # counter jumped by 2..max_delta: frames were lost, this one is usable
    REPEATED = "REPEATED"  # same counter as the last frame: not new data
    WRONG_SEQUENCE = "WRONG_SEQUENCE"  # counter jumped by more than max_delta, or is 15
    WRONG_CRC = "WRONG_CRC"
    WRONG_LENGTH = "WRONG_LENGTH"
    NO_NEW_DATA = "NO_NEW_DATA"  # timeout: nothing usable arrived within timeout_ns
    INITIAL = "INITIAL"  # first frame after start or after a timeout: counter not yet known

    @property
    def usable(self) -> bool:
        """The frame is intact and new (the state machine still decides whether it may be used)."""
        return self in _USABLE


class E2EState(enum.Enum):
    """AUTOSAR E2E state machine states; only VALID data may be used."""

    NODATA = "NODATA"
    INIT = "INIT"
    VALID = "VALID"
    INVALID = "INVALID"


# tuples, not sets: ``in`` finds a member by identity, where a set would call Enum's __hash__ (Python code) on
# every check of every received frame
_USABLE: tuple[E2EStatus, ...] = (E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL)
_ERRORS: tuple[E2EStatus, ...] = (E2EStatus.WRONG_SEQUENCE, E2EStatus.WRONG_CRC, E2EStatus.WRONG_LENGTH)


def counter_delta(previous: int, current: int) -> int:
    """Counter steps from ``previous`` to ``current`` in the 0..14 cycle."""
    return (current - previous) % COUNTER_MODULO


class E2ESender:
    """One per sent message: the Profile 1 alive counter 0..14, the sending side of :class:`E2EReceiver`.

    The codec is stateless (like cantools' ``Message``): the counter of a message's stream lives here, with the
    ECU that sends it, so one contract can serve every ECU.
    """

    def __init__(self, data_id: int | None) -> None:
        self.data_id = data_id  # None: an unprotected message's stream, whose counter goes nowhere
        self.counter = 0  # the counter of the next frame

    def next_counter(self) -> int:
        """The counter for the frame about to be sent; the stream moves on by one."""
        counter = self.counter
        self.counter = (counter + 1) % COUNTER_MODULO
        return counter


class E2EReceiver:
    """One per received message: Profile 1 check plus the NODATA → INIT → VALID/INVALID state machine.

    The state machine keeps the last ``window`` check results. INIT → VALID and INVALID → VALID need at least
    ``min_ok`` usable results and no error in the window; VALID → INVALID when the window holds more than
    ``max_errors_valid`` errors, or on a timeout. :attr:`valid` is true only when the state is VALID *and* the
    frame just checked is new and intact, so a repeated, corrupt or out-of-sequence frame is never used.
    """

    def __init__(
        self,
        data_id: int,
        *,
        length: int = 8,
        max_delta: int = 2,
        timeout_ns: int,
        window: int = 4,
        min_ok: int = 2,
        max_errors_valid: int = 1,
        start_ns: int = 0,
    ) -> None:
        if not 1 <= max_delta <= COUNTER_MAX:
            raise InputError(f"E2E max_delta must be 1..{COUNTER_MAX}, got {max_delta}")
        if timeout_ns <= 0:
            raise InputError(f"E2E timeout must be positive, got {timeout_ns} ns")
        if not 1 <= min_ok <= window:
            raise InputError(f"E2E min_ok must be 1..window ({window}), got {min_ok}")
        self.data_id = data_id
        self.length = length
        self.max_delta = max_delta
        self.timeout_ns = int(timeout_ns)
        self.min_ok = min_ok
        self.max_errors_valid = max_errors_valid
        self.state = E2EState.NODATA
        self.status: E2EStatus = E2EStatus.NO_NEW_DATA
        self._window: deque[E2EStatus] = deque(maxlen=window)
        self._oks = self._errors = 0  # usable and error results in the window, kept as it moves
        self._crc_ok = crc_checker(data_id)
        self._last_counter: int | None = None
        self._last_ok_ns = int(start_ns)

    @property
    def valid(self) -> bool:
        """May the data of the frame just checked be used now."""
        return self.state is E2EState.VALID and self.status in _USABLE

    def check(self, payload: bytes, now_ns: int) -> E2EStatus:
        """Check one received payload at time ``now_ns`` and advance the state machine."""
        status = self.profile_check(payload)
        self.status = status
        if status in _USABLE:
            self._last_ok_ns = int(now_ns)
        self._advance(status)
        return status

    def poll_timeout(self, now_ns: int) -> bool:
        """True (and the data unusable from now on) if no usable frame arrived within ``timeout_ns``."""
        if now_ns - self._last_ok_ns <= self.timeout_ns:
            return False
        self.status = E2EStatus.NO_NEW_DATA
        self._last_counter = None  # the next frame starts a new sequence (INITIAL)
        self._window.clear()
        self._oks = self._errors = 0
        if self.state is not E2EState.NODATA:
            self.state = E2EState.INVALID
        return True

    def profile_check(self, payload: bytes) -> E2EStatus:
        """The Profile 1 check of one payload (length, CRC, counter against the last one) without the state
        machine: :meth:`check` minus what only a receiver that uses the data needs (a log's review counts
        the statuses, and the state machine's work was as much again)."""
        if len(payload) != self.length:
            return E2EStatus.WRONG_LENGTH
        if not self._crc_ok(payload):
            return E2EStatus.WRONG_CRC
        counter = payload[COUNTER_BYTE] & 0x0F
        if counter > COUNTER_MAX:
            return E2EStatus.WRONG_SEQUENCE
        previous, self._last_counter = self._last_counter, counter
        if previous is None:
            return E2EStatus.INITIAL
        delta = counter_delta(previous, counter)
        if delta == 0:
            return E2EStatus.REPEATED
        if delta == 1:
            return E2EStatus.OK
        if delta <= self.max_delta:
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.WRONG_SEQUENCE  # resynchronised on this counter; the window decides when to trust

    def _advance(self, status: E2EStatus) -> None:
        if status is E2EStatus.REPEATED:
            return  # neither good nor bad news: the window does not move
        if self.state is E2EState.NODATA:
            if status in _ERRORS:
                return
            self.state = E2EState.INIT
        window = self._window
        if len(window) == window.maxlen:  # the oldest result leaves the window
            oldest = window[0]
            if oldest in _USABLE:
                self._oks -= 1
            elif oldest in _ERRORS:
                self._errors -= 1
        window.append(status)
        if status in _USABLE:
            self._oks += 1
        elif status in _ERRORS:
            self._errors += 1
        oks, errors = self._oks, self._errors
        if self.state is E2EState.VALID:
            if errors > self.max_errors_valid:
                self.state = E2EState.INVALID
        elif errors == 0 and oks >= self.min_ok:
            self.state = E2EState.VALID
        elif self.state is E2EState.INIT and errors > 0:
            self.state = E2EState.INVALID


class PlainReceiver:
    """The receiver of a message without E2E protection (a network map's ``e2e = "none"``): timeouts only.

    It has :class:`E2EReceiver`'s interface, so an ECU treats both alike, but nothing in such a frame tells a
    repeated or corrupted one from new data: every frame of the right length is new and usable (``OK``), and the
    data are VALID from the first such frame until ``timeout_ns`` passes without one (then INVALID until the
    next frame).
    """

    data_id = None

    def __init__(self, *, length: int = 8, timeout_ns: int, start_ns: int = 0) -> None:
        if timeout_ns <= 0:
            raise InputError(f"receive timeout must be positive, got {timeout_ns} ns")
        self.length = length
        self.timeout_ns = int(timeout_ns)
        self.state = E2EState.NODATA
        self.status: E2EStatus = E2EStatus.NO_NEW_DATA
        self._last_ok_ns = int(start_ns)

    @property
    def valid(self) -> bool:
        return self.state is E2EState.VALID and self.status is E2EStatus.OK

    def check(self, payload: bytes, now_ns: int) -> E2EStatus:
        status = self.status = self.profile_check(payload)
        if status is E2EStatus.OK:
            self._last_ok_ns = int(now_ns)
            self.state = E2EState.VALID
        return status

    def poll_timeout(self, now_ns: int) -> bool:
        if now_ns - self._last_ok_ns <= self.timeout_ns:
            return False
        self.status = E2EStatus.NO_NEW_DATA
        if self.state is not E2EState.NODATA:
            self.state = E2EState.INVALID
        return True

    def profile_check(self, payload: bytes) -> E2EStatus:
        """Only the length can be checked."""
        return E2EStatus.OK if len(payload) == self.length else E2EStatus.WRONG_LENGTH
