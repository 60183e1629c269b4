"""canhil trace decode / plot: same text as cantools decode, JSON lines, clear errors, plots to files."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from canhil.bus.candump import LogFrame
from canhil.bus.frame import Frame
from canhil.cli import main
from canhil.codec import build_codecs, load_database
from canhil.trace.candump import CandumpWriter
from test_trace_corpus import Loader
from test_trace_review import run_cli  # the same in-process CLI runner

DBC = Path(__file__).resolve().parents[1] / "dbc" / "canhil.dbc"


def mixed_log(path: Path, n: int = 600, seed: int = 5) -> None:
    """Frames of every message of the DBC with random in-range values, written by canhil's writer."""
    codecs = list(build_codecs(load_database(DBC)).values())
    rnd = random.Random(seed)
    tx = {c.name: c.sender() for c in codecs if c.data_id is not None}
    with CandumpWriter(path) as w:
        for i in range(n):
            c = codecs[i % len(codecs)]
            values = {s.name: rnd.randint(*s.raw_bounds()) * s.scale + s.offset for s in c.signals}
            data = c.encode(values, counter=tx[c.name].next_counter() if c.name in tx else None)
            w.write(1_600_000_000 + i * 0.0005, Frame(c.frame_id, data, extended=c.extended))


def test_text_is_identical_to_cantools_decode(tmp_path, capsys):
    log = tmp_path / "mixed.log"
    mixed_log(log)
    code, out, err = run_cli(["trace", "decode", str(log), "--dbc", str(DBC)], capsys)
    assert code == 0 and "600 frames: 600 decoded" in err
    with log.open() as stdin:
        ref = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)], stdin=stdin,
                             capture_output=True, text=True, timeout=120, check=True).stdout
    assert out.splitlines() == ref.splitlines()


def test_json_lines(tmp_path, capsys):
    log = tmp_path / "mixed.log"
    mixed_log(log, n=60)
    code, out, _ = run_cli(["trace", "decode", str(log), "--dbc", str(DBC), "--json-lines"], capsys)
    records = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and len(records) == 60
    sensors = next(r for r in records if r["message"] == "VDM_Sensors")
    assert set(sensors) == {"line", "timestamp", "channel", "id", "extended", "kind", "data", "message", "signals",
                            "nonfinite", "error"}
    assert sensors["id"] == 0x1A0 and sensors["kind"] == "data" and sensors["error"] is None
    assert set(sensors["signals"]) >= {"YawRate", "SampleTime", "AliveCounter", "Crc"}
    assert any(r["extended"] and r["message"] == "BCM_Climate" for r in records)
    db = load_database(DBC)
    for r in records:  # the values (and labels) are cantools' own
        ref = db.get_message_by_name(r["message"]).decode(bytes.fromhex(r["data"]))
        assert r["signals"] == {k: v if isinstance(v, (int, float)) else str(v) for k, v in ref.items()}
    code, numbers, _ = run_cli(["trace", "decode", str(log), "--dbc", str(DBC), "--json-lines", "--choices",
                                "numbers"], capsys)
    for line in numbers.splitlines():
        r = json.loads(line)
        ref = db.get_message_by_name(r["message"]).decode(bytes.fromhex(r["data"]), decode_choices=False)
        assert r["signals"] == ref


def test_corrupt_frames_unknown_ids_and_garbage_are_shown_and_counted(tmp_path, capsys):
    log = tmp_path / "t.log"
    log.write_text("(1.000000) can0 1A1#00112233445566\n"       # 7 bytes: wrong length
                   "(1.010000) can0 1A1#0011223344556677\n"     # bad CRC
                   "(1.020000) can0 123#R\n"
                   "(1.030000) can0 7AB#11\n"
                   "not a frame at all\n"
                   "(1.040000) can0 20000088#0000000000000000\n")
    code, out, err = run_cli(["trace", "decode", str(log), "--dbc", str(DBC)], capsys)
    lines = out.splitlines()
    assert code == 0 and len(lines) == 5
    assert lines[0].endswith(":: LCC_Command: length 7, expected 8")
    assert ":: LCC_Command(Crc: 0," in lines[1] and "!! CRC 0x00, expected 0x" in lines[1]
    assert lines[2].endswith(":: Unknown frame id 291 (0x123)")
    assert lines[3].endswith(":: Unknown frame id 1963 (0x7ab)")
    assert lines[4].endswith(":: error frame (classes 0x88)")
    assert f"{log}:5: bad line (expected '(timestamp) channel frame')" in err
    assert "1 LCC_Command WRONG_CRC" in err and "1 LCC_Command WRONG_LENGTH" in err and "1 bad lines" in err
    assert run_cli(["trace", "decode", str(log), "--dbc", str(DBC), "--strict"], capsys)[0] == 1


def test_decode_errors_are_one_line(tmp_path, capsys):
    code, _, err = run_cli(["trace", "decode", str(tmp_path / "nope.log"), "--dbc", str(DBC)], capsys)
    assert code == 1 and err.strip().count("\n") == 0 and "does not exist" in err
    broken = tmp_path / "broken.dbc"
    broken.write_text("BO_ oops\n")
    log = tmp_path / "t.log"
    log.write_text("(1.0) can0 100#00\n")
    code, _, err = run_cli(["trace", "decode", str(log), "--dbc", str(broken)], capsys)
    assert code == 1 and f"{broken}:1:" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as info:
        main(["trace", "decode"])
    assert info.value.code == 2


def test_plot_signals_to_png(tmp_path, capsys):
    log = tmp_path / "mixed.log"
    mixed_log(log, n=400)
    png = tmp_path / "p.png"
    code, out, _ = run_cli(["trace", "plot", str(log), "--dbc", str(DBC), "YawRate", "LCC_Command.FyfDemand",
                            "-o", str(png)], capsys)
    assert code == 0 and png.read_bytes()[:4] == b"\x89PNG"
    assert "VDM_Sensors.YawRate: 21 samples" in out and "LCC_Command.FyfDemand: 21 samples" in out


@pytest.mark.parametrize(("signal", "message"), [
    ("NoSuchSignal", "is in no message"),
    ("AliveCounter", "is in several messages"),
    ("Nope.YawRate", "no message 'Nope'"),
    ("VDM_Sensors.Nope", "has no signal 'Nope'"),
])
def test_plot_bad_signal_names(tmp_path, capsys, signal, message):
    log = tmp_path / "mixed.log"
    mixed_log(log, n=20)
    code, _, err = run_cli(["trace", "plot", str(log), "--dbc", str(DBC), signal, "-o", str(tmp_path / "p.png")],
                           capsys)
    assert code == 1 and message in err and err.count("\n") == 1


def test_channel_filter(tmp_path, capsys):
    log = tmp_path / "two.log"
    log.write_text("(1.000000) can0 0B0#0000000000000000\n(1.001000) can1 0B0#0100000000000000\n")
    code, out, _ = run_cli(["trace", "decode", str(log), "--dbc", str(DBC), "--channel", "can1"], capsys)
    assert code == 0 and out.count("\n") == 1 and "can1 0B0#01" in out
    code, out, err = run_cli(["trace", "decode", str(log), "--dbc", str(DBC), "--channel", "vcan0"], capsys)
    assert code == 1 and out == "" and "no frames on channel 'vcan0'" in err


def test_json_lines_escape_a_channel_given_on_the_command_line(tmp_path, capsys):
    """A channel chosen with --channel is copied into JSON text only where it needs no escapes."""
    log = tmp_path / "odd-channel.log"
    log.write_text('(1.000000) c"an\\0 0B0#0000000000000000\n(1.001000) can1 0B0#0100000000000000\n')
    code, out, _ = run_cli(["trace", "decode", str(log), "--dbc", str(DBC), "--json-lines", "--channel",
                            'c"an\\0'], capsys)
    assert code == 0 and [json.loads(line)["channel"] for line in out.splitlines()] == ['c"an\\0']


def odd_lines(codecs, rnd: random.Random) -> list[str]:
    """Lines of every shape the checked parser knows, good and bad, around frames of the DBC's messages."""
    c = rnd.choice(codecs)
    ident = f"{c.frame_id:08X}" if c.extended else f"{c.frame_id:03X}"
    values = {s.name: rnd.randint(*s.raw_bounds()) * s.scale + s.offset for s in c.signals}
    payload = c.encode(values, counter=rnd.randrange(15) if c.data_id is not None else None).hex()
    return [
        f"(1.{rnd.randrange(10**6):06d}) can0 {ident}#{payload.upper()}\n",  # plain
        f"(1.5) can0 {ident}#{payload}\n",  # lowercase payload
        f"(1.5) can0 {ident.lower()}#{payload}\n",  # lowercase identifier
        f"(1.5) can0 {ident}#{payload.upper()}  \t\n",  # trailing blanks
        f"(000.5) can0 {ident}#{payload.upper()}\n",  # zeros before the seconds (JSON numbers have none)
        f"(0000000000001.5) can0 {ident}#{payload.upper()}\n",  # 13 digits of seconds: too many
        f"(1.5) can0 {ident}#{payload.upper()}\r\n",  # a CR before the line end
        f"(1.5) can0 {ident}#{payload.upper()} R\n",  # direction
        f"(1.5) can1 {ident}#{payload.upper()}\n",  # other channel
        f"(1.5) c\"an\\0 {ident}#{payload.upper()}\n",  # a channel JSON must escape
        f"(1.5) {'bus-' * 16}{rnd.randrange(3)} {ident}#{payload.upper()}\n",  # a channel longer than any interface's
        f"(1.5) ca\x1cn0 {ident}#{payload.upper()}\n",  # a separator str.split knows, the pattern does not
        f"  (1.5) can0 {ident}#{payload.upper()}\n",  # leading blanks
        f"(1e3) can0 {ident}#{payload.upper()}\n",  # exponent timestamp
        f"(inf) can0 {ident}#{payload.upper()}\n",
        f"(1.5) can0 {ident}#{payload.upper()[:-1]}\n",  # odd hex digits
        f"(1.5) can0 {ident}#{payload.upper()[:-2]}\n",  # wrong length
        f"(1.5) can0 {ident}#{payload.upper()[:2]}00{payload.upper()[4:]}\n",  # counter changed: bad CRC if E2E
        f"(1.5) can0 {ident}#{'.'.join(payload[i:i + 2] for i in range(0, len(payload), 2))}\n",
        f"(1.5) can0 {ident}#R\n",
        f"(1.5) can0 {ident}##1{payload}\n",
        "(1.5) can0 7AB#11\n",  # unknown identifier
        "(1.5) can0 20000088#0000000000000000\n",  # error frame
        "(1.5) can0 1234#00\n",
        "garbage\n",
        "\n",
    ]


@pytest.mark.parametrize("channel", [None, "can0"])
@pytest.mark.parametrize("style", ["text", "json", "json-numbers"])
def test_short_path_and_checked_path_agree_on_every_kind_of_line(tmp_path, channel, style):
    """decode_candump (pattern + generated formatters) must give what the checked parser + text() give."""
    from canhil.trace.decode import Decoder, Style, output_lines
    from canhil.trace.reader import LogReader

    db = load_database(DBC)
    codecs = list(build_codecs(db).values())
    rnd = random.Random(11)
    lines = [rnd.choice(odd_lines(codecs, rnd)) for _ in range(3000)]
    lines += [lines[i] for i in range(0, 3000, 7)]  # repeated payloads: the lazily filled tables hit
    log = tmp_path / "odd.log"
    log.write_text("".join(lines) + "(2.0) can0 0B0#00000000000000")  # no line end at the end
    style = Style(json=style != "text", choices=style != "json-numbers")
    fast, slow = Decoder(db, style), Decoder(db, style)
    fast_reader, slow_reader = LogReader(log), LogReader(log)
    fast_text = "".join(fast.decode_candump(fast_reader, channel))
    pairs = ((line, f) for line, f in slow_reader.lines() if channel is None or f.channel == channel)
    slow_text = "".join(output_lines(slow, pairs))
    if style.json:  # the same records; a timestamp may be written with other trailing zeros
        assert [json.loads(x) for x in fast_text.splitlines()] == [json.loads(x) for x in slow_text.splitlines()]
    else:
        assert fast_text.splitlines() == slow_text.splitlines()
    assert fast.counts == slow.counts and fast.counts.decoded > 1000
    assert fast_reader.report == slow_reader.report and fast_reader.report.truncated


SCALINGS_DBC = """VERSION ""
BS_:
BU_: A
BO_ 256 Scaled: 8 A
 SG_ Tenth : 0|17@1- (0.1,0) [-6553.6|6553.5] "m" A
 SG_ Kelvin : 17|13@1+ (0.01,-273.15) [-273.15|-191.24] "degC" A
 SG_ Tiny : 30|18@1+ (1.1e-07,0) [0|0.03] "" A
 SG_ Neg : 48|16@1- (-0.3,0) [-9830.1|9830.4] "N" A
BO_ 257 Wide: 8 A
 SG_ Big : 0|64@1+ (1,0) [0|1.8446744073709552e+19] "" A
BO_ 258 Mixed: 8 A
 SG_ IntScale : 7|24@0- (3,1) [-25165823|25165825] "" A
 SG_ IntFloat : 31|32@0+ (3,0.5) [0|12884901885.5] "" A
"""


def test_compiled_values_are_python_repr_of_cantools_scaling():
    """The compiled formatter writes raw * scale + offset with cantools' operands exactly as Python's repr does
    (signed, big-endian, 64-bit, int and float scalings, negative scales giving 0.0 and not -0.0)."""
    import cantools

    from canhil.trace.decode import Decoder

    db = cantools.database.load_string(SCALINGS_DBC, "dbc")
    decoder = Decoder(db)
    rnd = random.Random(4)
    payloads = [bytes(8), b"\xff" * 8] + [rnd.randbytes(8) for _ in range(3000)]
    for msg in db.messages:
        for data in payloads:
            frame = LogFrame(1, 0.0, "can0", msg.frame_id, False, data)
            values = msg.decode(data, decode_choices=False)
            parts = []
            for sig in msg.signals:
                raw = msg.decode(data, scaling=False)[sig.name]
                value = values[sig.name]
                assert repr(value) == repr(raw * sig.conversion.scale + sig.conversion.offset) or sig.scale == 1
                parts.append(f"{sig.name}: {value!r}" + (f" {sig.unit}" if sig.unit else ""))
            assert decoder.text(frame) == f"{msg.name}(" + ", ".join(parts) + ")"
            assert decoder._core.body(msg.frame_id, False, data) is not None  # written by the compiled formatter


def test_plot_writes_exactly_the_path_it_names(tmp_path, capsys):
    log = tmp_path / "mixed.log"
    mixed_log(log, n=60)
    out_path = tmp_path / "plot_without_suffix"
    code, out, _ = run_cli(["trace", "plot", str(log), "--dbc", str(DBC), "YawRate", "-o", str(out_path)], capsys)
    assert code == 0 and f"wrote {out_path}" in out and out_path.read_bytes()[:4] == b"\x89PNG"
    assert not out_path.with_suffix(".png").exists()


def test_scaling_operands_are_those_of_cantools_conversions():
    """The network's signals get the operands cantools' conversion factory gives (ints stay ints: they decide
    whether a value prints as 2 or 2.0)."""
    from cantools.database.conversion import BaseConversion, IdentityConversion

    from canhil.trace.decode import conversion

    for scale in (1, 1.0, 2, 2.0, 0.5, -1, -1.0, -0.3, 1.1e-07, 3, 1e20):
        for offset in (0, 0.0, 1, 1.0, -40, -40.0, 0.5, -273.15):
            for is_float in (False, True):
                conv = BaseConversion.factory(scale, offset, None, is_float)
                want = (conv.scale, conv.offset, isinstance(conv, IdentityConversion))
                got = conversion(scale, offset, is_float)
                assert got == want and [type(x) for x in got] == [type(x) for x in want], (scale, offset, is_float)


def test_a_decoder_of_the_network_loads_cantools_only_for_a_frame_that_needs_it(tmp_path):
    """Intact frames of the packaged DBC are all written by the compiled formatter: cantools' database is not
    loaded; a bad CRC is decoded by cantools (values, then the CRC it expected), exactly as from the
    database, and loads it once."""
    from canhil.codec.network import Network, load_network
    from canhil.trace.decode import Decoder, Style
    from canhil.trace.reader import LogReader

    network, db = load_network(DBC), load_database(DBC)
    assert isinstance(network, Network)
    log = tmp_path / "mixed.log"
    mixed_log(log, n=200)
    good = log.read_text()
    line = next(x for x in good.splitlines() if " 1A0#" in x)  # VDM_Sensors: E2E protected
    bad = line[:-1] + ("0" if line[-1] != "0" else "1")
    for text, loaded in ((good, 0), (good + bad + "\n" + bad + "\n", 1)):
        log.write_text(text)
        for style in (Style(), Style(json=True)):
            database = Loader(db)
            decoder = Decoder(network, style, database)
            ours = "".join(decoder.decode_candump(LogReader(log)))
            assert ours == "".join(Decoder(db, style).decode_candump(LogReader(log)))
            assert database.calls == loaded
            assert sum(decoder.counts.errors.values()) == 2 * loaded


def test_a_decoder_of_a_network_needs_the_database_loader():
    from canhil.codec.network import load_network
    from canhil.trace.decode import Decoder

    with pytest.raises(TypeError):
        Decoder(load_network(DBC))


IMPORTED = """
import sys
from canhil.cli import main
assert main(sys.argv[1:]) == 0
print(sorted(m for m in ("cantools", "can") if m in sys.modules))
"""


@pytest.mark.parametrize("action", ["decode", "review"])
def test_a_second_start_of_trace_imports_neither_cantools_nor_python_can(tmp_path, action):
    """The DBC's network is cached on disk: only the first start parses the DBC with cantools."""
    log = tmp_path / "mixed.log"
    mixed_log(log, n=60)
    env = {**os.environ, "CANHIL_CACHE_DIR": str(tmp_path / "cache")}

    def start() -> str:
        return subprocess.run([sys.executable, "-c", IMPORTED, "trace", action, str(log), "--dbc", str(DBC)],
                              env=env, capture_output=True, text=True, check=True).stdout.splitlines()[-1]

    assert start() == "['can', 'cantools']"
    assert start() == "[]"


def test_the_compiled_output_comes_in_pieces_in_the_order_of_the_lines(tmp_path):
    """A chunk's output is handed on in pieces of about 64 kB (a larger block costs a page fault per 4 kB
    written), each piece and each line for the checked path in the order of the log's lines."""
    from canhil.trace.decode import Decoder, Style

    log = tmp_path / "mixed.log"
    mixed_log(log, n=3000)
    lines = log.read_text().splitlines(keepends=True)
    lines[1000] = "garbage\n"  # the checked path's, by number
    text = "".join(lines)
    for style in (Style(), Style(json=True)):
        decoder = Decoder(load_database(DBC), style)
        items = list(decoder._core.chunk(text, 1))
        assert [i for i in items if isinstance(i, int)] == [1001]
        pieces = [i for i in items if isinstance(i, bytes)]
        assert len(pieces) > 2 and all(len(p) < 65536 + 2048 for p in pieces)
        before, after = items[:items.index(1001)], items[items.index(1001) + 1:]
        assert b"".join(before).count(b"\n") == 1000 and b"".join(after).count(b"\n") == 1999
        assert decoder._core.decoded == 2999


def dumped_record(decoder, frame: LogFrame) -> str:
    """A frame's JSON line as ``json.dumps`` writes the dict of its fields (the reference for ``json_line``)."""
    import math

    out = {"line": frame.line, "timestamp": frame.timestamp if math.isfinite(frame.timestamp) else None,
           "channel": frame.channel, "id": frame.can_id, "extended": frame.extended,
           "kind": "error" if frame.error else "remote" if frame.remote else "fd" if frame.fd_flags is not None
           else "data", "data": frame.data.hex().upper(), "message": None, "signals": None, "nonfinite": None,
           "error": None}
    codec = decoder._codec(frame)
    if codec is not None:
        out["message"] = codec.name
        if not frame.remote:
            from canhil.trace.decode import json_values

            out["error"], values = decoder._decode(codec, frame.data)
            if values is not None:
                out["signals"], out["nonfinite"] = json_values(values)
    return json.dumps(out, separators=(",", ":")) + "\n"


@pytest.mark.parametrize("choices", [True, False])
def test_a_json_line_is_what_json_dumps_writes_for_the_frame(tmp_path, choices):
    """The checked path's JSON line, written from a format string, is byte for byte json.dumps of the frame's
    record: for every kind of line, non-finite values, and fields of other types than a candump log gives."""
    from canhil.trace.decode import Decoder, Style
    from canhil.trace.reader import LogReader
    from test_trace_corpus import CORPUS, random_log

    floats = load_database(CORPUS / "cantools" / "floating_point.dbc")
    random_log(floats, tmp_path / "floats.log", seed=2)
    db = load_database(DBC)
    rnd = random.Random(4)
    (tmp_path / "odd.log").write_text("".join(rnd.choice(odd_lines(list(build_codecs(db).values()), rnd))
                                              for _ in range(2000)))
    c = next(iter(build_codecs(db).values()))
    made = [LogFrame(7, t, channel, c.frame_id, extended, bytes(c.length))
            for t in (float("nan"), float("-inf"), 3, 1e-7) for channel in ("can0", 1, None, "kanal-ä\"")
            for extended in (False, 0)]
    for database, frames in ((db, [f for _, f in LogReader(tmp_path / "odd.log").lines()] + made),
                             (floats, [f for _, f in LogReader(tmp_path / "floats.log").lines()])):
        ours, reference = Decoder(database, Style(json=True, choices=choices)), \
            Decoder(database, Style(json=True, choices=choices))
        assert [ours.json_line(f) for f in frames] == [dumped_record(reference, f) for f in frames]
        assert ours.counts == reference.counts
    assert '"nonfinite":{' in "".join(ours.json_line(f) for f in frames)
