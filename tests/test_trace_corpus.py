"""Public DBCs and logs (tests/data/corpus, sources and licences in its README): canhil decodes every frame
exactly as cantools does, value for value and label for label, in text and in JSON."""

from __future__ import annotations

import gzip
import json
import math
import random
import re
from pathlib import Path

import cantools
import pytest
from cantools.subparsers.__utils__ import format_message

from canhil.codec import build_codecs
from canhil.codec.network import Network
from canhil.trace.decode import REFUSED, Decoder, Style, output_lines, refused
from canhil.trace.reader import LogReader

CORPUS = Path(__file__).resolve().parent / "data" / "corpus"
DATABASES = sorted(p for p in CORPUS.glob("*/*") if p.name.endswith((".dbc", ".dbc.gz", ".kcd", ".sym", ".arxml")))
LOGS = sorted((CORPUS / "python-can").iterdir())
REAL_CAR = CORPUS / "testdrive"  # a real car's candump recording and the DBC its recorder wrote for it
FRAMES_PER_MESSAGE = 40


def load(path: Path) -> cantools.database.Database:
    """As ``cantools decode`` loads it: strictly, else as ``--no-strict`` does."""
    if path.suffix == ".gz":
        text = gzip.decompress(path.read_bytes()).decode("cp1252")
        return _strict_or_not(lambda strict: cantools.database.load_string(text, "dbc", strict=strict))
    return _strict_or_not(lambda strict: cantools.database.load_file(path, strict=strict))


def _strict_or_not(loader):
    try:
        return loader(True)
    except cantools.database.Error:
        return loader(False)


def random_log(db: cantools.database.Database, path: Path, seed: int = 3) -> list[tuple[int, bytes]]:
    """Random payloads (and some of a wrong length) for every classical CAN message of ``db``."""
    rnd = random.Random(seed)
    frames = []
    by_id = {(m.frame_id, m.is_extended_frame): m for m in db.messages}  # the one cantools finds by its ID
    for msg in by_id.values():
        if msg.length > 8 or msg.is_container:
            continue
        for i in range(FRAMES_PER_MESSAGE):
            n = msg.length if i % 10 else rnd.randint(0, 8)
            frames.append((msg, rnd.randbytes(n)))
    rnd.shuffle(frames)
    with path.open("w") as f:
        for i, (msg, data) in enumerate(frames):
            ident = f"{msg.frame_id:08X}" if msg.is_extended_frame else f"{msg.frame_id:03X}"
            f.write(f"({1_600_000_000 + i / 1000:.6f}) can0 {ident}#{data.hex().upper()}\n")
    return frames


def cantools_text(msg, data: bytes) -> str:
    """What ``cantools decode --single-line`` prints after `` :: `` for a frame of ``msg``."""
    values = msg.decode_simple(data, True, allow_truncated=False, allow_excess=False)
    return format_message(msg, values, True).strip()


def cantools_values(msg, data: bytes, choices: bool) -> dict | None:
    try:
        values = msg.decode(data, decode_choices=choices, allow_truncated=False, allow_excess=False)
    except cantools.database.DecodeError:
        return None
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v if isinstance(v, (int, float))
            else str(v) for k, v in values.items()}


@pytest.mark.parametrize("path", DATABASES, ids=lambda p: p.name)
def test_text_equals_cantools_frame_by_frame(tmp_path, path):
    db = load(path)
    log = tmp_path / "random.log"
    frames = random_log(db, log)
    decoder = Decoder(db)
    reader = LogReader(log)
    lines = "".join(decoder.decode_candump(reader)).splitlines()
    assert len(lines) == len(frames) and reader.report.bad == 0
    errors = 0
    for line, (msg, data) in zip(lines, frames):
        ours = line.split(" :: ", 1)[1]
        try:
            msg.decode(data, allow_truncated=False, allow_excess=False)
        except cantools.database.DecodeError:  # cantools refuses it: so does canhil, counting it
            errors += 1
            assert not ours.startswith(f"{msg.name}("), line
            continue
        assert ours == cantools_text(msg, data), line
    assert sum(decoder.counts.errors.values()) == errors
    assert decoder.counts.decoded == len(frames) - errors


@pytest.mark.parametrize("choices", [True, False], ids=["labels", "numbers"])
@pytest.mark.parametrize("path", DATABASES, ids=lambda p: p.name)
def test_json_equals_cantools_frame_by_frame(tmp_path, path, choices):
    db = load(path)
    log = tmp_path / "random.log"
    frames = random_log(db, log, seed=4)
    out = "".join(Decoder(db, Style(json=True, choices=choices)).decode_candump(LogReader(log)))
    records = [json.loads(line) for line in out.splitlines()]  # strict JSON: no NaN or Infinity
    assert len(records) == len(frames)
    for record, (msg, data) in zip(records, frames):
        assert record["message"] == msg.name and bytes.fromhex(record["data"]) == data
        assert record["signals"] == cantools_values(msg, data, choices), record
        assert (record["error"] is None) == (record["signals"] is not None)


def real_car_frames(db: cantools.database.Database) -> list[tuple[str, object, bytes]]:
    """(line, cantools' message, data) of every frame of the real car's log (all its identifiers are in its DBC)."""
    frames = []
    with gzip.open(REAL_CAR / "TestDrive_CAN.head.log.gz", "rt") as f:
        for line in f:
            ident, data = line.split()[2].split("#")
            frames.append((line.rstrip("\n"), db.get_message_by_frame_id(int(ident, 16)), bytes.fromhex(data)))
    return frames


def test_a_real_cars_candump_log_decodes_like_cantools():
    """Every frame of a real car's recording: canhil's text is cantools' text, and where cantools cannot decode
    a frame (its DBC has overlapping signals) canhil says cantools' reason, after the message's name."""
    db = load(REAL_CAR / "ReferenceDBC.dbc.gz")
    frames = real_car_frames(db)
    reader = LogReader(REAL_CAR / "TestDrive_CAN.head.log.gz")
    decoder = Decoder(db)
    lines = "".join(decoder.decode_candump(reader)).splitlines()
    assert len(lines) == len(frames) and reader.report.bad == 0
    errors = 0
    for line, (original, msg, data) in zip(lines, frames):
        head, ours = line.split(" :: ", 1)
        assert head == original
        try:
            expected = cantools_text(msg, data)
        except cantools.database.DecodeError as exc:
            errors += 1
            expected = f"{msg.name}: {exc}"
        assert ours == expected, line
    assert 0 < errors < len(frames) / 2  # both paths: the compiled formatter and cantools' decode
    assert sum(decoder.counts.errors.values()) == errors
    assert decoder.counts.decoded == len(frames) - errors


def test_a_real_cars_candump_log_decodes_like_cantools_as_json():
    """The same frames as JSON lines (its DBC has no value tables: labels and numbers are the same)."""
    db = load(REAL_CAR / "ReferenceDBC.dbc.gz")
    frames = real_car_frames(db)
    reader = LogReader(REAL_CAR / "TestDrive_CAN.head.log.gz")
    out = "".join(Decoder(db, Style(json=True)).decode_candump(reader))
    records = [json.loads(line) for line in out.splitlines()]
    assert len(records) == len(frames)
    for record, (_, msg, data) in zip(records, frames):
        assert record["message"] == msg.name and bytes.fromhex(record["data"]) == data
        assert record["signals"] == cantools_values(msg, data, True), record
        assert (record["error"] is None) == (record["signals"] is not None)


@pytest.mark.parametrize("path", DATABASES, ids=lambda p: p.name)
def test_a_decoder_of_the_network_writes_what_one_of_cantools_database_writes(tmp_path, path):
    """``canhil trace decode`` describes the messages from the DBC's network (cached, so that a start imports
    no cantools): every frame comes out as with cantools' own database, in text and JSON, with labels or
    numbers; cantools' database is loaded only for the frames that need it, once."""
    db = load(path)
    log = tmp_path / "random.log"
    random_log(db, log, seed=6)
    network = Network.of(db)
    for style in (Style(), Style(choices=False), Style(json=True), Style(json=True, choices=False)):
        database = Loader(db)
        ours = "".join(Decoder(network, style, database).decode_candump(LogReader(log)))
        assert ours == "".join(Decoder(db, style).decode_candump(LogReader(log)))
        assert database.calls <= 1


class Loader:
    """A decoder's database loader that counts its calls."""

    def __init__(self, db: cantools.database.Database) -> None:
        self.db, self.calls = db, 0

    def __call__(self) -> cantools.database.Database:
        self.calls += 1
        return self.db


def test_the_corpus_has_what_real_databases_have():
    """The cases that broke decoding of real DBCs are in the corpus (else the tests above prove less)."""
    signals = [(db, m, s) for p in DATABASES for db in [load(p)] for m in db.messages for s in m.signals]
    assert any(s.choices and 11 <= s.length <= 16 for _, _, s in signals)  # value table on a wide signal
    assert any(s.is_multiplexer for _, _, s in signals)
    assert any(s.is_float for _, _, s in signals)
    assert any(s.scale < 0 for _, _, s in signals)
    assert any(s.byte_order == "big_endian" for _, _, s in signals)
    assert any(s.choices and s.scale != 1 for _, _, s in signals)  # labels by raw value, not scaled
    assert len(DATABASES) >= 25


@pytest.mark.parametrize("path", LOGS, ids=lambda p: p.name)
def test_python_can_logs_decode_like_cantools(path):
    """python-can's own sample logs (.asc, .asc.gz, .blf, .trc): every frame is read, each decoded line is
    cantools' text for the same frame; a message no bus can carry (a standard frame with an identifier beyond
    11 bits, in python-can's BLF sample) is a bad line, counted, not a frame."""
    import can

    db = load(CORPUS / "cantools" / "abs.dbc")
    reader = LogReader(path)
    decoder = Decoder(db)
    messages = [m for m in can.LogReader(path) if not m.is_error_frame]
    valid = [m for m in messages if m.is_extended_id or m.arbitration_id <= 0x7FF]
    decoded = [(line, f) for line, f in reader.lines() if not f.error]
    assert len(decoded) == len(valid) and not reader.report.truncated
    assert reader.report.bad == len(messages) - len(valid)
    for (_, frame), msg in zip(decoded, valid):
        assert frame.can_id == msg.arbitration_id and frame.data == (b"" if msg.is_remote_frame else msg.data)
        text = decoder.text(frame)
        if (frame.can_id, frame.extended) in decoder.codecs and not frame.remote and frame.fd_flags is None:
            codec = decoder.codecs[frame.can_id, frame.extended]
            if len(frame.data) == codec.length:
                assert text == cantools_text(codec.message, frame.data)


@pytest.mark.parametrize("form", ["default", "-ta", "-tz", "-tA"])
def test_candump_screen_output_decodes_like_cantools(tmp_path, form):
    """candump's screen output, which cantools decode reads too: each decoded line is cantools' text."""
    db = load(CORPUS / "opendbc" / "tesla_model3_party.dbc.gz")
    frames = random_log(db, tmp_path / "random.log", seed=5)[:400]
    stamps = {"default": "", "-ta": "(1600000000.{i:06d})  ", "-tz": "(000.{i:06d})  ",
              "-tA": "(2020-12-19 12:04:45.{i:06d})  "}[form]
    with (tmp_path / "screen.log").open("w") as f:
        for i, (msg, data) in enumerate(frames):
            ident = f"{msg.frame_id:08X}" if msg.is_extended_frame else f"{msg.frame_id:03X}"
            hexes = " ".join(f"{b:02X}" for b in data)
            f.write(f"{stamps.format(i=i)} vcan0  {ident}   [{len(data)}]  {hexes}\n")
    reader = LogReader(tmp_path / "screen.log")
    lines = "".join(Decoder(db).decode_candump(reader)).splitlines()
    assert len(lines) == len(frames) and reader.report.bad == 0
    for line, (msg, data) in zip(lines, frames):
        try:
            expected = cantools_text(msg, data)
        except cantools.database.DecodeError:
            continue
        assert line.split(" :: ", 1)[1] == expected


def test_review_of_a_python_can_log_reports_a_message_no_bus_carries_and_goes_on(capsys):
    """python-can's BLF sample holds standard frames with a 27-bit identifier: each is a bad line naming the
    file, the message and the reason, and the review ends with its verdict instead of a traceback."""
    from canhil.cli import main

    blf = CORPUS / "python-can" / "test_CanMessage.blf"
    assert main(["trace", "review", str(blf), "--bitrate", "500000"]) == 1  # nothing left that could be read
    err = capsys.readouterr().err
    assert f"{blf}:1: bad line (identifier 0x4444444 does not fit a standard frame's 11 bits)" in err
    assert "Traceback" not in err


REFUSING_DBC = """VERSION ""
BS_:
BU_: A
BO_ 1 LittleOverlap: 8 A
 SG_ Whole : 0|16@1+ (1,0) [0|65535] "" A
 SG_ Low : 0|8@1+ (1,0) [0|255] "" A
BO_ 2 LittleOutside: 2 A
 SG_ Wide : 8|12@1+ (0.5,0) [0|2047] "m" A
BO_ 3 BigOverlap: 4 A
 SG_ Word : 7|16@0+ (1,0) [0|65535] "" A
 SG_ Second : 15|8@0- (1,0) [-128|127] "" A
BO_ 4 BigOutside: 2 A
 SG_ Late : 15|12@0+ (1,0) [0|4095] "" A
BO_ 5 AcrossByteOrders: 2 A
 SG_ Little : 0|8@1+ (1,0) [0|255] "" A
 SG_ Big : 7|8@0+ (1,0) [0|255] "" A
BO_ 6 Fine: 2 A
 SG_ A : 0|8@1+ (1,0) [0|255] "" A
 SG_ B : 15|8@0+ (1,0) [0|255] "" A
BO_ 7 Adjacent: 3 A
 SG_ One : 0|12@1+ (1,0) [0|4095] "" A
 SG_ Two : 12|12@1+ (1,0) [0|4095] "" A
"""


def refusing_databases() -> list[cantools.database.Database]:
    """Every corpus database with messages cantools refuses on every frame, and cases made for it."""
    made = cantools.database.load_string(REFUSING_DBC, "dbc", strict=False)
    return [made, *(load(p) for p in (*DATABASES, REAL_CAR / "ReferenceDBC.dbc.gz"))]


def test_refused_messages_are_exactly_those_cantools_refuses_on_every_frame():
    """``refused`` (overlapping signals or signals outside the message, in one byte order) finds exactly the
    messages whose every frame of the right length cantools' decode refuses, with the reason canhil writes for
    them; a message it does not find decodes (or fails otherwise) as cantools says."""
    rnd = random.Random(8)
    found = {}
    for db in refusing_databases():
        for codec in build_codecs(db).values():
            msg = codec.message
            if msg.is_container or msg.length > 8 or any(s.multiplexer_ids or s.is_multiplexer for s in msg.signals):
                continue
            outcomes = set()
            for _ in range(12):
                try:
                    msg.decode(rnd.randbytes(msg.length), allow_truncated=False, allow_excess=False)
                    outcomes.add(None)
                except cantools.database.DecodeError as exc:
                    outcomes.add(str(exc))
            assert (outcomes == {REFUSED}) == refused(codec), (msg.name, outcomes)
            found[msg.name] = refused(codec)
    made = ["LittleOverlap", "LittleOutside", "BigOverlap", "BigOutside"]
    assert all(found[name] for name in made) and not any(found[n] for n in ("AcrossByteOrders", "Fine", "Adjacent"))
    assert sum(found.values()) >= len(made) + 10  # the real car's 8, one of hyundai_i30's and of mazda_3's


def refused_log(db: cantools.database.Database, path: Path, seed: int = 9) -> list[str]:
    """Lines of every message ``refused`` finds, written as candump and other tools write them: timestamps with
    and without trailing and leading zeros, lowercase hex, trailing blanks, CRs, wrong lengths, remote frames;
    returns the lines of the right length in uppercase hex (those that the compiled formatter writes)."""
    rnd = random.Random(seed)
    codecs = [c for c in build_codecs(db).values() if refused(c)]
    lines, right = [], []
    for i in range(600):
        c = rnd.choice(codecs)
        n = c.length if i % 5 else rnd.randint(0, 8)
        ident = f"{c.frame_id:08X}" if c.extended else f"{c.frame_id:03X}"
        data = rnd.randbytes(n).hex()
        stamp = rnd.choice([f"{1_600_000_000 + i / 10:.6f}", f"{1_600_000_000 + rnd.random():.6f}", f"{i / 8:.3f}",
                            f"000{i}.{i % 10}0", f"{i}.000000", f"0.0000{i % 10}", f"{i % 3}.{'0' * 60}1"])
        end = rnd.choice(["", "", " ", "\t", "\r"])
        lines.append(f"({stamp}) can0 {ident}#{data if i % 7 == 0 else data.upper()}{end}\n")
        if n == c.length and i % 7:
            right.append(lines[-1])
        if i % 50 == 0:
            lines.append(f"({stamp}) can0 {ident}#R\n")
    path.write_text("".join(lines))
    return right


@pytest.mark.parametrize("style", [Style(), Style(json=True), Style(json=True, choices=False)],
                         ids=["text", "json", "json-numbers"])
def test_frames_of_refused_messages_come_out_byte_for_byte_as_through_cantools(tmp_path, style):
    """The compiled formatter writes a frame of a message that cantools refuses on every frame as the checked
    path writes it after cantools' decode (JSON with the timestamp that json.dumps writes), and counts it the
    same; the frames of the right length need no cantools at all."""
    for k, db in enumerate(refusing_databases()):
        if not any(refused(c) for c in build_codecs(db).values()):
            continue
        log = tmp_path / f"refused{k}.log"
        right = refused_log(db, log, seed=k)
        compiled, reader = Decoder(db, style), LogReader(log)
        ours = "".join(compiled.decode_candump(reader))
        checked, checked_reader = Decoder(db, style), LogReader(log)
        theirs = "".join(output_lines(checked, checked_reader.lines()))
        assert ours.encode() == theirs.encode()
        assert compiled.counts == checked.counts and reader.report == checked_reader.report
        assert sum(compiled.counts.errors.values()) >= len(right) > 100
        (tmp_path / "right.log").write_text("".join(right))
        database = Loader(db)
        out = "".join(Decoder(Network.of(db), style, database).decode_candump(LogReader(tmp_path / "right.log")))
        assert database.calls == 0 and len(out.splitlines()) == len(right)


# -- against cantools' own refusals, its --no-strict decode and its identifier lookup --------------------------
def _on_disk(path: Path, tmp_path: Path) -> Path:
    """A corpus database as a file of its own format (the opendbc copies are gzipped)."""
    if path.suffix != ".gz":
        return path
    out = tmp_path / path.name[:-3]
    out.write_bytes(gzip.decompress(path.read_bytes()))
    return out


@pytest.mark.parametrize("path", DATABASES, ids=lambda p: p.name)  # the real car's DBC among them
def test_a_database_is_refused_exactly_when_cantools_refuses_it_with_its_whole_reason(tmp_path, path):
    """Strict loading refuses a database exactly when cantools' strict ``load_file`` does, and the one-line
    error is the file and cantools' own reason, whole (its message names the message and the signal)."""
    from canhil.codec.dbc import load_database
    from canhil.codec.network import load_network
    from canhil.errors import ParseError

    file = _on_disk(path, tmp_path)
    try:
        cantools.database.load_file(file, strict=True)
        reason = None
    except cantools.database.Error as exc:
        fmt = file.suffix.lower()[1:]
        reason = str(getattr(exc, f"e_{fmt}", None) or exc)
    for loader in (load_database, load_network):
        if reason is None:
            loader(file)
            continue
        with pytest.raises(ParseError) as info:
            loader(file)
        assert str(info.value) == f"{file}: {reason}" and "\n" not in str(info.value)
        assert re.search(r"in message \w+\.$", reason), reason  # cantools names the message, canhil keeps it
    loader(file, strict=False)


def cantools_no_strict_text(msg, data: bytes) -> str:
    """What ``cantools decode --no-strict --single-line`` prints after `` ::`` for a frame of ``msg``, as its
    ``format_message_by_frame_id`` makes it once it has found the message (found here by the frame's message:
    the command's lookup by identifier value misses extended messages with identifiers below 0x800)."""
    try:
        values = msg.decode_simple(data, True, allow_truncated=True, allow_excess=True)
    except cantools.database.DecodeError as exc:
        return str(exc)
    return format_message(msg, values, True).strip()


@pytest.mark.parametrize("path", DATABASES, ids=lambda p: p.name)
def test_no_strict_decodes_short_and_long_frames_as_cantools_decode_no_strict(tmp_path, path):
    """With ``--no-strict`` a frame shorter or longer than its message (a tenth of the random log, 0 to 8
    bytes) decodes to the signals it holds, as cantools' --no-strict decode prints them (where cantools cannot
    decode a frame, canhil gives its reason after the message's name); the frames of the right length as
    before."""
    db = load(path)
    log = tmp_path / "random.log"
    frames = random_log(db, log, seed=11)
    decoder = Decoder(db, lenient=True)
    lines = "".join(decoder.decode_candump(LogReader(log))).splitlines()
    assert len(lines) == len(frames)
    wrong = 0
    for line, (msg, data) in zip(lines, frames):
        ours = line.split(" :: ", 1)[1]
        theirs = cantools_no_strict_text(msg, data)
        if not theirs.startswith(f"{msg.name}("):
            theirs = f"{msg.name}: {theirs}"  # cantools' reason without the name
        assert ours == theirs, line
        wrong += len(data) != msg.length
    assert wrong > 0


def test_the_no_strict_decode_command_prints_what_cantools_decode_no_strict_prints(tmp_path, capsys):
    """The two command lines on one log of short, long and right frames: line for line the same text."""
    import subprocess
    import sys

    from canhil.cli import main

    gz = CORPUS / "opendbc" / "tesla_model3_party.dbc.gz"
    dbc = _on_disk(gz, tmp_path)
    db = load(gz)
    log = tmp_path / "random.log"
    frames = random_log(db, log, seed=12)[:3000]
    log.write_text("".join(log.read_text().splitlines(keepends=True)[:3000]))
    theirs = subprocess.run([sys.executable, "-m", "cantools", "decode", "--no-strict", "-s", str(dbc)],
                            input=log.read_text(), capture_output=True, text=True, timeout=120, check=True).stdout
    assert main(["trace", "decode", str(log), "--dbc", str(dbc), "--no-strict"]) == 0
    ours = capsys.readouterr().out.splitlines()
    assert len(ours) == len(theirs.splitlines()) == len(frames)
    for line, expected, (msg, _) in zip(ours, theirs.splitlines(), frames):
        head, text = expected.split(" :: ", 1)
        if not text.startswith(f"{msg.name}("):  # cantools' reason: canhil writes it after the message's name
            expected = f"{head} :: {msg.name}: {text}"
        assert line == expected
    assert sum(len(d) != m.length for m, d in frames) > 50  # a tenth less the draws of the right length


def test_eight_digit_identifiers_of_standard_messages_decode_as_cantools_decodes_them(tmp_path, capsys):
    """A logger that writes every identifier with 8 digits: cantools decode finds the standard message by the
    identifier's value; canhil decodes the same frames to the same text, and says so in one line."""
    import subprocess
    import sys

    from canhil.cli import main

    gz = CORPUS / "opendbc" / "toyota_prius_2010_pt.dbc.gz"
    dbc = _on_disk(gz, tmp_path)
    db = load(gz)
    assert not any(m.is_extended_frame for m in db.messages)
    log = tmp_path / "eight.log"
    frames = random_log(db, log, seed=13)
    log.write_text("".join(f"({1_600_000_000 + i / 1000:.6f}) can0 {m.frame_id:08X}#{d.hex().upper()}\n"
                           for i, (m, d) in enumerate(frames)))
    theirs = subprocess.run([sys.executable, "-m", "cantools", "decode", "-s", str(dbc)], input=log.read_text(),
                            capture_output=True, text=True, timeout=120, check=True).stdout.splitlines()
    assert main(["trace", "decode", str(log), "--dbc", str(dbc)]) == 0
    captured = capsys.readouterr()
    ours = captured.out.splitlines()
    assert len(ours) == len(theirs) == len(frames)
    for line, (msg, data), expected in zip(ours, frames, theirs):
        if len(data) == msg.length:  # (cantools' reason for a wrong length is its own text)
            assert line == expected
        assert f":: {msg.name}" in line
    notes = [line for line in captured.err.splitlines() if "note:" in line]
    assert len(notes) == 1 and f"{len(frames)} frames with 8-digit (extended) identifiers" in notes[0]
    assert "wrong DBC" not in captured.err
    assert main(["trace", "review", str(log), "--dbc", str(dbc)]) == 1  # the review says exactly why not
    err = capsys.readouterr().err
    assert "have the identifiers of standard messages" in err and "wrong DBC?" not in err
