"""SecOC: AES-CMAC against RFC 4493, the secured PDU's layout, freshness reconstruction and attacks rejected."""

from __future__ import annotations

import random

import pytest

from canhil.errors import CanhilError, InputError, SecOCError
from canhil.secure.keys import Key
from canhil.secure.secoc import (
    PROFILE_1,
    SYNC_SEARCHES,
    JoiningReceiver,
    SecOCProfile,
    SecOCReceiver,
    SecOCSender,
    aes_cmac,
)

RFC_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
DATA_ID = 0x01A1
PDU = bytes.fromhex("3c01011a000a5000")


@pytest.mark.parametrize(
    "message, tag",
    [
        ("", "bb1d6929e95937287fa37d129b756746"),
        ("6bc1bee22e409f96e93d7e117393172a", "070a16b46b4d4144f79bdd9dd04a287c"),
        (
            "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e5130c81c46a35ce411",
            "dfa66747de9ae63030ca32611497c827",
        ),
        (
            "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
            "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710",
            "51f0bebf7e3b9d92fc49741779363cfe",
        ),
    ],
)
def test_aes_cmac_matches_rfc_4493(message, tag):
    assert aes_cmac(RFC_KEY, bytes.fromhex(message)).hex() == tag


def pair(profile: SecOCProfile = PROFILE_1, key: bytes = RFC_KEY) -> tuple[SecOCSender, SecOCReceiver]:
    return SecOCSender(DATA_ID, Key(key), profile), SecOCReceiver(DATA_ID, Key(key), profile)


def test_secured_pdu_is_pdu_low_freshness_and_the_msb_of_the_cmac_over_id_pdu_and_full_freshness():
    sender, _ = pair()
    sender.freshness = 0x12344  # next value 0x12345: low byte 0x45 goes in the frame
    secured = sender.protect(PDU)
    full = bytes.fromhex("01a1") + PDU + bytes.fromhex("00012345")
    assert secured == PDU + b"\x45" + aes_cmac(RFC_KEY, full)[:3]
    assert len(secured) == len(PDU) + SecOCProfile().trailer_bytes == 12


def test_a_stream_is_accepted_in_order_and_the_wrap_of_the_truncated_value_carries():
    sender, receiver = pair()
    sender.freshness = receiver.last = 250  # the low byte wraps 0xFF → 0x00 ten frames in
    for i in range(600):
        pdu = PDU[:-1] + bytes([i & 0xFF])
        assert receiver.verify(sender.protect(pdu)) == pdu
    assert receiver.last == sender.freshness == 850
    assert receiver.accepted == 600 and receiver.rejected == 0


def test_lost_frames_within_the_window_are_tolerated_and_beyond_it_rejected():
    profile = SecOCProfile(window=16)
    sender, receiver = pair(profile)
    assert receiver.verify(sender.protect(PDU)) == PDU
    for _ in range(15):
        sender.protect(PDU)  # lost on the way
    assert receiver.verify(sender.protect(PDU)) == PDU  # 16 above the last accepted: the edge of the window
    for _ in range(16):
        sender.protect(PDU)
    assert receiver.verify(sender.protect(PDU)) is None  # 17 above: outside
    assert receiver.failures["window"] == 1 and receiver.last == 17


def test_after_a_long_outage_the_receiver_resynchronises_within_its_window_only():
    sender, receiver = pair()  # window 1024: four epochs of the 8-bit truncated freshness value
    assert receiver.verify(sender.protect(PDU)) == PDU
    for _ in range(700):
        sender.protect(PDU)  # lost: e.g. while the sender was bus-off
    assert receiver.verify(sender.protect(PDU)) == PDU and receiver.last == 702
    for _ in range(1100):
        sender.protect(PDU)
    assert receiver.verify(sender.protect(PDU)) is None and receiver.last == 702
    assert receiver.rejected == 1


def test_a_reordered_frame_is_stale_and_rejected_after_the_newer_one():
    sender, receiver = pair()
    first, second = sender.protect(PDU), sender.protect(PDU)
    assert receiver.verify(second) == PDU
    assert receiver.verify(first) is None
    assert receiver.failures["stale"] == 1 and receiver.last == 2


def test_a_replayed_frame_is_rejected_at_once_and_later():
    sender, receiver = pair()
    recorded = sender.protect(PDU)
    assert receiver.verify(recorded) == PDU
    assert receiver.verify(recorded) is None  # at once: same freshness, not newer
    for _ in range(300):
        receiver.verify(sender.protect(PDU))
    assert receiver.verify(recorded) is None  # much later: the low byte comes round again
    assert receiver.failures["stale"] == 2 and receiver.rejected == 2 and receiver.accepted == 301


def test_a_replay_older_than_one_epoch_of_the_truncated_freshness_is_stale_not_a_mac_failure():
    sender, receiver = pair()
    recorded = [sender.protect(PDU[:-1] + bytes([i])) for i in range(3)]
    for frame in recorded:
        assert receiver.verify(frame) is not None
    for _ in range(1000):  # 1000 frames later: four epochs of the 8-bit freshness value
        assert receiver.verify(sender.protect(PDU)) == PDU
    assert all(receiver.verify(frame) is None for frame in recorded)
    assert receiver.failures == {"length": 0, "window": 0, "mac": 0, "stale": 3}
    forged = bytearray(recorded[0])
    forged[-1] ^= 1  # not a copy of an accepted frame: a MAC failure
    assert receiver.verify(bytes(forged)) is None and receiver.failures["mac"] == 1


def test_a_frame_with_a_wrong_mac_or_changed_payload_is_rejected_and_leaves_the_state_alone():
    sender, receiver = pair()
    good = sender.protect(PDU)
    forged = bytearray(good)
    forged[4] ^= 0x01  # change the command, keep freshness and MAC
    assert receiver.verify(bytes(forged)) is None
    assert receiver.verify(good) == PDU  # the forgery did not advance the freshness value
    assert receiver.failures["mac"] == 1


def test_a_different_key_or_data_id_does_not_verify():
    sender = SecOCSender(DATA_ID, Key(RFC_KEY))
    other_key = SecOCReceiver(DATA_ID, Key(bytes(16)))
    other_id = SecOCReceiver(DATA_ID + 1, Key(RFC_KEY))
    secured = sender.protect(PDU)
    assert other_key.verify(secured) is None and other_id.verify(secured) is None


def test_short_frames_are_rejected_as_length():
    _, receiver = pair()
    assert receiver.verify(b"\x01\x02\x03\x04") is None and receiver.failures["length"] == 1


def test_thousands_of_forged_and_replayed_frames_are_all_rejected():
    rng = random.Random(12)
    sender, receiver = pair()
    recorded = []
    used = 0
    for i in range(4000):
        real = sender.protect(PDU[:-1] + bytes([i & 0xFF]))
        recorded.append(real)
        used += receiver.verify(real) is not None
        # forged: random command with every freshness guess and a random MAC
        forged = bytes(rng.randrange(256) for _ in range(8)) + bytes([rng.randrange(256)]) + rng.randbytes(3)
        assert receiver.verify(forged) is None
        # sniffed frame with a changed command
        tampered = bytearray(real)
        tampered[rng.randrange(8)] ^= 1 << rng.randrange(8)
        assert receiver.verify(bytes(tampered)) is None
        # replay of any frame recorded earlier in the run
        assert receiver.verify(rng.choice(recorded)) is None
    assert used == receiver.accepted == 4000
    assert receiver.rejected == 3 * 4000
    assert receiver.failures["stale"] > 0 and receiver.failures["mac"] > 0


def test_the_sender_stops_when_its_freshness_counter_is_exhausted():
    profile = SecOCProfile(counter_bits=8, fv_bits=8, window=256)
    sender, receiver = pair(profile)
    sender.freshness = 254
    receiver.last = 254
    assert receiver.verify(sender.protect(PDU)) == PDU
    with pytest.raises(SecOCError, match="exhausted"):
        sender.protect(PDU)


@pytest.mark.parametrize(
    "kwargs", [{"mac_bits": 20}, {"mac_bits": 0}, {"fv_bits": 0}, {"fv_bits": 40}, {"window": 0}, {"window": 4097}]
)
def test_profiles_that_do_not_fit_are_input_errors(kwargs):
    with pytest.raises(InputError):
        SecOCProfile(**kwargs)


def test_no_key_material_in_reprs_or_errors():
    sender, receiver = pair()
    for text in (repr(sender), repr(receiver), str(Key(RFC_KEY)), repr({"k": Key(RFC_KEY)}), repr(vars(sender))):
        assert RFC_KEY.hex() not in text.lower() and str(RFC_KEY) not in text
    assert repr(Key(RFC_KEY)) == "Key(<redacted>)"
    with pytest.raises(CanhilError) as err:
        SecOCSender(0x10000, Key(RFC_KEY))
    assert RFC_KEY.hex() not in str(err.value)


def test_a_receiver_with_a_pdu_length_refuses_other_lengths():
    sender = SecOCSender(DATA_ID, Key(RFC_KEY))
    receiver = SecOCReceiver(DATA_ID, Key(RFC_KEY), pdu_length=8)
    assert receiver.verify(sender.protect(PDU[:7])) is None and receiver.failures["length"] == 1
    assert receiver.verify(sender.protect(PDU)) == PDU


def joining(sender_start: int) -> tuple[SecOCSender, JoiningReceiver]:
    return SecOCSender(DATA_ID, Key(RFC_KEY), start=sender_start), JoiningReceiver(DATA_ID, Key(RFC_KEY))


def test_a_stream_joined_mid_run_is_synchronised_on_its_first_frames_and_then_accepted():
    sender, receiver = joining(50_000)  # far beyond the window of a receiver starting at 0
    frames = [sender.protect(PDU[:-1] + bytes([i])) for i in range(20)]
    plain = SecOCReceiver(DATA_ID, Key(RFC_KEY))
    assert all(plain.verify(f) is None for f in frames)  # what the review showed: every frame a MAC failure
    used = [receiver.verify(f) for f in frames]
    assert used[0] is None and used[1:] == [f[:8] for f in frames[1:]]
    assert receiver.synchronised and receiver.synchronised_at == 50_002 and receiver.last == 50_020
    assert receiver.failures["unsynchronised"] == 1 and receiver.rejected == 1 and receiver.accepted == 19


def test_a_joining_receiver_of_a_stream_from_its_start_uses_every_frame_after_the_first():
    sender, receiver = joining(0)
    assert receiver.verify(sender.protect(PDU)) is None
    assert all(receiver.verify(sender.protect(PDU)) == PDU for _ in range(5)) and receiver.synchronised_at == 2
    assert receiver.rejected == receiver.failures["unsynchronised"] == 1


def test_an_old_frame_first_in_the_log_does_not_capture_the_synchronisation():
    sender, receiver = joining(0)
    old = sender.protect(PDU)  # freshness 1, replayed at the start of a log taken much later
    sender.freshness = 9_000
    genuine = [sender.protect(PDU) for _ in range(5)]
    assert receiver.verify(old) is None and receiver.verify(genuine[0]) is None  # two tentative values
    assert [receiver.verify(f) for f in genuine[1:]] == [PDU] * 4
    assert receiver.synchronised_at == 9_002 and receiver.failures["unsynchronised"] == 2
    assert receiver.verify(old) is None and receiver.failures["stale"] == 1  # a copy of a frame seen authentic


def test_forgeries_between_the_genuine_frames_of_a_joined_stream_never_count_as_authentic():
    rng = random.Random(3)
    sender, receiver = joining(70_000)
    used = 0
    for _ in range(50):
        used += receiver.verify(sender.protect(PDU)) is not None
        forged = PDU + bytes([sender.freshness + 1 & 0xFF]) + rng.randbytes(3)  # the next freshness, a guessed MAC
        assert receiver.verify(forged) is None
    assert receiver.synchronised and used == receiver.accepted == 49
    assert receiver.failures["mac"] + receiver.failures["unsynchronised"] == 51


def test_joining_gives_up_after_a_bounded_number_of_searches():
    receiver = JoiningReceiver(DATA_ID, Key(RFC_KEY), sync_limit=1 << 12)  # 16 CMACs a search, for speed
    rng = random.Random(4)
    for _ in range(3 * SYNC_SEARCHES):
        assert receiver.verify(rng.randbytes(12)) is None
    assert receiver.searches == SYNC_SEARCHES and not receiver.synchronised
    assert receiver.failures["unsynchronised"] == 3 * SYNC_SEARCHES
    sender = SecOCSender(DATA_ID, Key(RFC_KEY), start=(1 << 12) + 10)  # beyond what is searched
    late = JoiningReceiver(DATA_ID, Key(RFC_KEY), sync_limit=1 << 12)
    assert all(late.verify(sender.protect(PDU)) is None for _ in range(3)) and not late.synchronised
