"""``canhil trace decode|review|plot``: read a CAN log back with the DBC.

Exit status: 0 when the log was read, even if some lines were bad (each bad line goes to stderr with file,
line and reason, and is counted: in the summary on stderr, and in review's JSON); 1 when it could not be read
at all (missing or unreadable file, no frame in it, none on --channel, none of the DBC's messages), or with
--strict when any line was bad, the log was cut, or (review --secoc) a frame of a keyed message failed its
SecOC verification or the freshness never synchronised; 3 when ``review --controller`` gives a verdict and it
fails (this takes precedence over 1); 2 for usage errors.
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canhil.bus.canfd import DEFAULT_DATA_BITRATE
from canhil.cli import _common as t
from canhil.cli import _view as vw
from canhil.cli._common import format_table, print_json
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.network import Network, load_network, with_periods
from canhil.codec.roles import RoleMap, load_map
from canhil.control.law import load_controller
from canhil.errors import InputError, ParseError
from canhil.files import read_json
from canhil.trace.decode import Decoder, Style, output_lines
from canhil.trace.plot import collect, plot_review, plot_series, resolve_signals
from canhil.trace.reader import LogReader
from canhil.trace.review import Limits, Reviewer
from canhil.view.replay import LogReplay

if TYPE_CHECKING:
    from cantools.database import Database

COMMAND = "trace"
HELP = "decode, review and plot CAN logs (candump -L, .asc, .blf) with the DBC"
DESCRIPTION = ("Read a CAN log back with the DBC: decode every frame, review the timing, E2E, loop delay, "
               "saturation, bus load and intrusion checks of a run, or plot signals against time.")
EPILOG = ("exit status: 0 the log was read (bad lines reported and counted), 1 it could not be read at all (or "
          "--strict and a bad line, or a SecOC failure under review --secoc), 3 a verdict failed, 2 usage")

EXIT_NOT_READ = 1
EXIT_VERDICT_FAILED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="trace_command", metavar="ACTION", parser_class=type(parser), required=True)

    p = sub.add_parser("decode", help="one line per frame with decoded signals (like cantools decode -s)",
                       description="Decode a log: one line per frame with its decoded signals, the same values "
                                   "and labels as cantools decode, or one JSON object per frame.")
    _common(p)
    p.add_argument("--json-lines", action="store_true",
                   help="one JSON object per frame instead of text (NaN/infinite values as null, their text in "
                        "'nonfinite')")
    p.add_argument("--choices", choices=("labels", "numbers"), default="labels",
                   help="values with a label in the DBC as the label (labels, the default) or as the number "
                        "(numbers), like cantools' decode_choices")
    p.set_defaults(_action=_decode)

    p = sub.add_parser("review", help="timing, E2E, loop delay, saturation and bus load of a log",
                       description="Review a log: periods and gaps of every message, E2E failures, the loop "
                                   "delay (sampling to command end of frame), saturation, oscillation, the "
                                   "vehicle's fallbacks, bus load, intrusion checks and, with --controller, a "
                                   "verdict: a table of named checks against its tau_max and u_max (exit 3 when "
                                   "one fails).")
    _common(p)
    _review_options(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--plot", metavar="FILE.png", help="write the loop-delay histogram and bus load plot")
    p.set_defaults(_action=_review)

    p = sub.add_parser("view", help="replay a log in the live view (a browser panel) at a chosen speed",
                       description="Replay a log in the live view: the plots of a running loop and the review's "
                                   "figures as they grow; it can be paused. Exit status as trace review.")
    _common(p)
    _review_options(p)
    vw.add_view(p, speed=True, default="0")
    p.set_defaults(_action=_view)

    p = sub.add_parser("plot", help="plot signals against time to a PNG",
                       description="Plot the decoded values of one or more signals against the log's time to a "
                                   "PNG file.")
    _common(p)
    p.add_argument("signals", nargs="+", metavar="SIGNAL", help="Signal or Msg.Signal")
    p.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the PNG file to write")
    p.set_defaults(_action=_plot)


def _review_options(p: argparse.ArgumentParser) -> None:
    """What the review of a log takes (review and view)."""
    p.add_argument("--network", type=Path, metavar="FILE.toml",
                   help="network map the loop ran on: its DBC (unless --dbc) and its roles (default: the packaged "
                        "canhil.toml)")
    p.add_argument("--controller", metavar="FILE.json", help="controller file: verdict against its tau_max/u_max")
    p.add_argument("--bitrate", type=t.bitrate, metavar="N",
                   help="bus bit rate in bit/s for the bus load (else taken from --summary; no load without)")
    p.add_argument("--data-bitrate", type=t.bitrate, metavar="N",
                   help="CAN FD data-phase bit rate in bit/s for the bus load of FD frames that switch bit rate "
                        f"(BRS), at least --bitrate (else taken from --summary; default {DEFAULT_DATA_BITRATE}, or "
                        "--bitrate if faster)")
    p.add_argument("--summary", metavar="FILE.json",
                   help="the run's summary (canhil sim/run --summary): its bus bit rates are used")
    p.add_argument("--window", type=t.window, default=1.0, metavar="S",
                   help="bus load window in seconds, at least 1e-6 (default 1.0, as canbusload)")
    p.add_argument("--secoc", metavar="KEYS.toml", help="key file: verify the SecOC authenticators of secured frames")


def _common(p: argparse.ArgumentParser) -> None:
    p.epilog = EPILOG
    p.add_argument("log", metavar="LOG",
                   help="candump log: -L, or candump's screen output (default, -ta/-td/-tz/-tA); '-' for stdin; "
                        ".asc/.blf/.trc/.csv/.db/.mf4 via python-can; any of them compressed as .gz")
    p.add_argument("--dbc", metavar="DBC", help="DBC, ARXML, KCD or SYM file (default: the packaged canhil.dbc)")
    p.add_argument("--no-strict", action="store_true",
                   help="load the DBC without cantools' consistency checks and (decode) decode frames shorter or "
                        "longer than their message as far as they go, as cantools decode --no-strict does")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 if any line of the log is bad or the log is cut (review --secoc: or a SecOC failure)")
    p.add_argument("--channel", metavar="NAME", help="only frames of this channel")


def run(args: argparse.Namespace) -> int:
    return args._action(args)


# -- shared ---------------------------------------------------------------------------------------------------
def _open(args: argparse.Namespace) -> tuple[LogReader, Network | Database, str, RoleMap | None]:
    """The log's reader, the DBC's network (cached: no cantools import) or, when a message needs cantools to
    decode, its cantools database, the DBC's path and the ``--network`` map (then the DBC is the map's, with its
    periods applied; None without one)."""
    network = getattr(args, "network", None)
    if network is not None:
        roles = load_map(network, dbc=args.dbc)
        db = with_periods(load_network(roles.dbc, strict=not args.no_strict), roles)
        return LogReader(args.log), db, str(roles.dbc), roles
    dbc = args.dbc if args.dbc is not None else str(default_dbc_path())
    db = load_network(dbc, strict=not args.no_strict)
    return LogReader(args.log), db, dbc, None


def _filtered(frames: Any, channel: str | None) -> Any:
    return frames if channel is None else (f for f in frames if f.channel == channel)


def _report_problems(reader: LogReader, strict: bool, known: int | None = None, frames: int = 0, dbc: str = "",
                     channel: str | None = None, why: str | None = None) -> int:
    """Print the log's problems to stderr, one per line; return the exit status they call for (``why``: the
    reason none of the frames is the DBC's, when it is known).

    Bad lines and a cut last line are reported and, unless ``strict``, do not fail: the rest of the log was
    read. A log without frames (or none on ``channel``, or none the DBC knows) was not read at all.
    """
    report = reader.report
    problems = report.problems()
    fatal = report.frames == 0
    if channel is not None and not frames and report.frames:
        problems.append(f"{reader.path}: no frames on channel {channel!r}")
        fatal = True
    if frames and known == 0:
        problems.append(f"{reader.path}: none of its {frames} frames is a message of {dbc} ({why or 'wrong DBC?'})")
        fatal = True
    for line in problems:
        print(f"canhil trace: {line}", file=sys.stderr)
    failed = fatal or (strict and (report.bad or report.truncated))
    return EXIT_NOT_READ if failed else 0


# -- decode ---------------------------------------------------------------------------------------------------
def _decode(args: argparse.Namespace) -> int:
    reader, db, dbc, _ = _open(args)
    decoder = Decoder(db, Style(json=args.json_lines, choices=args.choices == "labels"),
                      functools.partial(load_database, dbc, strict=not args.no_strict), lenient=args.no_strict)
    stdout = sys.stdout
    buffer = getattr(stdout, "buffer", None)  # None: a text-only stdout (captured by a test, or replaced)
    encoding = None if buffer is None else stdout.encoding
    if reader.is_candump:
        out = decoder.decode_candump(reader, args.channel, encoding, stdout.errors or "strict")
    else:
        pairs = reader.lines()
        if args.channel is not None:
            pairs = ((line, f) for line, f in pairs if f.channel == args.channel)
        out = output_lines(decoder, pairs)
    _write(out)
    counts = decoder.counts
    frames = counts.decoded + counts.unknown + sum(counts.errors.values()) + sum(counts.other.values())
    print(f"canhil trace: {reader.path}: {frames} frames: {counts.summary()}; {reader.report.bad} bad lines",
          file=sys.stderr)
    if counts.extended_as_standard:
        print(f"canhil trace: {reader.path}: note: {counts.extended_as_standard} frames with 8-digit (extended) "
              f"identifiers that no extended message of {dbc} has were decoded as its standard messages of the same "
              "identifier, as cantools decode does (some loggers write every identifier with 8 digits)",
              file=sys.stderr)
    known = frames - counts.unknown - counts.other.get("error", 0)
    return _report_problems(reader, args.strict, known, frames, dbc, args.channel)


def _write(chunks: Any) -> None:
    """Write chunks of text (str, or bytes already in stdout's encoding) to stdout: a text stream's ``write``
    costs a sixth of decoding a log, so bytes go to its buffer."""
    stdout = sys.stdout
    stdout.flush()
    buffer = getattr(stdout, "buffer", None)
    if buffer is None:
        stdout.writelines(chunks)
    else:
        encoding, errors = stdout.encoding, stdout.errors
        for chunk in chunks:
            buffer.write(chunk if chunk.__class__ is bytes else chunk.encode(encoding, errors))
    stdout.flush()


# -- review ---------------------------------------------------------------------------------------------------
def _review(args: argparse.Namespace) -> int:
    reviewer, reader, db, dbc = _reviewer(args)
    for frames in reader.frame_chunks():
        reviewer.add_all(frames)
    result = {"log": reader.path, "dbc": dbc, "input": reader.report.to_dict(), **reviewer.result()}
    if args.json:
        print_json(result)
    else:
        print(format_review(result))
    if args.plot:
        plot_review(result, args.plot, f"canhil trace review: {reader.path}")
    return _review_status(args, reader, result, db, dbc)


def _review_status(args: argparse.Namespace, reader: LogReader, result: dict[str, Any], db: Network | Database,
                   dbc: str) -> int:
    status = _report_problems(reader, args.strict, result["known_frames"], result["frames"], dbc, args.channel,
                              _why_unknown(db, result))
    if args.strict and _secoc_failed(result["intrusion"]):
        print(f"canhil trace: {reader.path}: SecOC verification failed (see the intrusion checks)", file=sys.stderr)
        status = EXIT_NOT_READ
    verdict = result.get("verdict")
    if verdict is not None and not verdict["passed"]:
        return EXIT_VERDICT_FAILED
    return status


def _view(args: argparse.Namespace) -> int:
    """The log replayed in the live view; then the review's text, as trace review prints it."""
    reviewer, reader, db, dbc = _reviewer(args)
    meta: dict[str, Any] = {"log": str(reader.path), "bus": f"{reviewer.bitrate} bit/s" if reviewer.bitrate else None,
                            "u_max_n": reviewer.limits.u_max, "delay_bound_s": _summary_bound(args.summary)}
    with vw.serving(args, "trace") as server:
        replay = LogReplay(reviewer, server.link, speed=args.view_speed, meta=meta)
        replay.play(reader.frame_chunks())
        result = {"log": reader.path, "dbc": dbc, "input": reader.report.to_dict(), **reviewer.result()}
        if replay.actions:
            result["actions"] = replay.actions
        print(format_review(result))
        replay.finish(result)
        status = _review_status(args, reader, result, db, dbc)
        server.hold(args.view_linger)
    return status


def _summary_bound(path: str | None) -> float | None:
    """The worst-case loop delay a run's summary gives (``loop_delay_budget.total_s``), if any."""
    if not path:
        return None
    budget = _read_summary(path).get("loop_delay_budget")
    total = budget.get("total_s") if isinstance(budget, dict) else None
    return float(total) if isinstance(total, (int, float)) and not isinstance(total, bool) else None


def _reviewer(args: argparse.Namespace) -> tuple[Reviewer, LogReader, Network | Database, str]:
    """The review of ``args.log`` as its options ask, before any frame: its reviewer, reader, database and the
    DBC's path."""
    limits = _limits(args.controller) if args.controller else Limits()
    bitrate, summary_data_bitrate = args.bitrate, None
    if bitrate is None and args.summary:
        bitrate, summary_data_bitrate = _summary_bitrates(args.summary)
    data_bitrate = args.data_bitrate or summary_data_bitrate or max(DEFAULT_DATA_BITRATE, bitrate or 0)
    if bitrate is not None and data_bitrate < bitrate:
        raise InputError(f"--data-bitrate {data_bitrate} is below the arbitration bit rate {bitrate}: "
                         "the CAN FD data phase is never slower")
    keys = None
    if args.secoc:
        keys = dict(t.read_key_file(args.secoc, COMMAND).keys)
    reader, db, dbc, roles = _open(args)
    reviewer = Reviewer(db, bitrate=bitrate, data_bitrate=data_bitrate, window_s=args.window,
                        channel=args.channel, limits=limits, dbc_path=dbc, keys=keys, keys_path=args.secoc,
                        roles=roles)
    return reviewer, reader, db, dbc


def _secoc_failed(ids: dict[str, Any]) -> bool:
    """A keyed message had frames SecOC rejects, or its freshness never synchronised."""
    return any(ids["mac_failures"].values()) or any(not s["synchronised"] and s["frames_before"]
                                                    for s in ids["secoc_sync"].values())


def _why_unknown(db: Network | Database, result: dict[str, Any]) -> str | None:
    """Why a review found none of the DBC's messages, when its frames' 8-digit identifiers name standard ones
    (some loggers write every identifier so): the review does not take an extended frame for a standard one."""
    standard = {m.frame_id for m in db.messages if not m.is_extended_frame}
    named = [name for name in result.get("intrusion", {}).get("unknown_ids", {})
             if len(name) == 8 and int(name, 16) in standard]
    if not named:
        return None
    return (f"its extended frames {', '.join(named[:5])}{' ...' if len(named) > 5 else ''} have the identifiers of "
            "standard messages: a review does not take an extended frame for a standard message; trace decode "
            "decodes them as those messages, as cantools does")


def _limits(path: str) -> Limits:
    """tau_max and u_max from a controller file (validated by the control package's loader)."""

    cf = load_controller(path)
    return Limits(tau_max_s=float(cf.tau_max), u_max=float(cf.u_max))


def _summary_bitrates(path: str) -> tuple[int, int | None]:
    """``bus.bitrate`` and ``bus.data_bitrate`` (None if it has none) of a run summary written by
    ``canhil sim/run --summary``."""
    data = _read_summary(path)
    bitrate = data.get("bus", {}).get("bitrate") if isinstance(data.get("bus"), dict) else None
    if not _positive_int(bitrate):
        raise ParseError("no positive integer 'bus.bitrate' in this summary", path=path)
    data_bitrate = data["bus"].get("data_bitrate")
    if data_bitrate is not None and not (_positive_int(data_bitrate) and data_bitrate >= bitrate):
        raise ParseError("'bus.data_bitrate' of this summary is not an integer of at least 'bus.bitrate'", path=path)
    return bitrate, data_bitrate


def _positive_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x > 0


def _read_summary(path: str) -> dict[str, Any]:
    """A run summary written by ``canhil sim/run --summary``, as a JSON object."""
    data = read_json(path, "summary")
    if not isinstance(data, dict):
        raise ParseError("not a JSON object (a run summary)", path=path)
    return data


def _span(seconds: float) -> str:
    return f"{seconds * 1000:.3f} ms" if seconds < 1 else f"{seconds:.3f} s"


LISTED_EPISODES = 20  # the text lists this many; --json has them all


def _episodes(section: dict[str, Any], what: str = "") -> str:
    """"N episodes", and which of them the text lists when it cannot list them all."""
    n, kept = section["episode_count"], len(section["episodes"])
    text = f"{n} episodes {what}".rstrip()
    if min(kept, LISTED_EPISODES) < n:
        text += f" (the first {min(kept, LISTED_EPISODES)} listed; --json lists " + \
            ("all)" if kept == n else f"the first {kept})")
    return text


def _ms(x: float | None) -> str:
    return "" if x is None else f"{x * 1000:.3f}"


def _value(x: float | None, unit: str) -> str:
    """A check's value or limit with its unit (seconds as ms, fractions as %)."""
    if x is None:
        return "-"
    if unit == "s":
        return f"{x * 1000:.3f} ms"
    if unit == "fraction":
        return f"{x * 100:.1f} %"
    return f"{x:g} {unit}" if isinstance(x, int) else f"{x:.1f} {unit}"


def format_review(r: dict[str, Any]) -> str:
    out = [f"log {r['log']}  ({r['frames']} frames, {r['duration_s'] or 0:.3f} s, time base {r['time_base']}; "
           f"{r['unknown_frames']} unknown, {r['error_frames']} error frames, {r['input']['bad_lines']} bad lines)"]
    rows = []
    for m in r["messages"]:
        e2e = m["e2e"]
        rows.append({
            "message": m["name"], "id": f"0x{m['frame_id']:X}", "count": m["count"], "cycle_ms": m["cycle_ms"],
            "period_ms": _ms(m["period_mean_s"]), "jitter_ms": _ms(m["period_jitter_s"]),
            "max_ms": _ms(m["period_max_s"]), "gaps": m["gaps"],
            "crc": e2e.get("WRONG_CRC", 0), "length": e2e.get("WRONG_LENGTH", 0),
            "counter": e2e.get("REPEATED", 0) + e2e.get("WRONG_SEQUENCE", 0),
            "lost": e2e.get("OK_SOME_LOST", 0), "timeout": e2e.get("NO_NEW_DATA", 0),
            "secoc": m["secoc_unused"],
        })
    columns = list(rows[0]) if rows else ["message"]
    if not any(row["secoc"] for row in rows):
        columns = [c for c in columns if c != "secoc"]
    out += ["", "messages (jitter = standard deviation of the period; counter = repeated + out of sequence"
                + ("; secoc = frames SecOC did not pass, not counted in the others" if "secoc" in columns else "")
                + ")", format_table(rows, columns)]
    d = r.get("loop_delay_s")
    if d is not None:
        out += ["", f"loop delay (sample to command end of frame): {d['count']} matched, {d['unmatched']} unmatched"]
        if d["count"]:
            out.append(f"  min {_ms(d['min'])} ms  median {_ms(d['median'])} ms  p99 {_ms(d['p99'])} ms  "
                       f"max {_ms(d['max'])} ms")
            h = d["histogram"]
            top = max(h["counts"]) or 1
            for lo, hi, n in zip(h["edges"], h["edges"][1:], h["counts"]):
                out.append(f"  {lo * 1000:8.3f} .. {hi * 1000:8.3f} ms {n:7d} {'#' * round(40 * n / top)}")
    s = r.get("saturation")
    if s is not None and s["commands"] and s.get("note"):
        out += ["", f"saturation: {s['note']}"]
    elif s is not None and s["commands"] and s["u_max"] is None:
        out += ["", f"saturation: u_max {s['u_max_source']}; max |FyfDemand| {s['max_abs_fyf_demand']:g} N over "
                    f"{s['commands']} commands"]
    elif s is not None and s["commands"]:
        out += ["", f"saturation: {s['fraction'] * 100:.2f} % of {s['commands']} commands at |FyfDemand| = u_max "
                    f"{s['u_max']:g} N ({s['u_max_source']}); {_episodes(s)}; "
                    f"max |FyfDemand| {s['max_abs_fyf_demand']:g} N"]
        out += [f"  {e['start']:.6f} .. {e['end']:.6f} s" for e in s["episodes"][:LISTED_EPISODES]]
    c = r.get("ctrl_status")
    if c is not None and c.get("note"):
        out += ["", f"CtrlStatus: {c['note']}"]
    if c is not None and c["counts"]:
        counts = ", ".join(f"{k} {v}" for k, v in c["counts"].items())
        out += ["", f"CtrlStatus: {counts}; {_episodes(c, 'other than ACTIVE')}"]
        out += [f"  {e['status']:<10} {e['start']:.6f} .. {e['end']:.6f} s ({e['commands']} commands)"
                for e in c["episodes"][:LISTED_EPISODES]]
    o = r.get("oscillation")
    if o is not None:
        if o["fyf_hf_rms_n"] is None:
            out += ["", f"oscillation (Fyf above 3 Hz after the steering): not measured: {o['problem']}"]
        else:
            out += ["", f"oscillation (Fyf above 3 Hz after the steering, {o['fyf']} against {o['steer']}): "
                        f"{o['fyf_hf_rms_n']:.1f} N RMS, dominant {o['fyf_hf_peak_hz']:.1f} Hz, "
                        f"{o['window_s'][0]:.3f} .. {o['window_s'][1]:.3f} s"]
    f = r.get("fallback")
    if f is not None and f["loop_closed_at_s"] is not None:
        out += ["", f"vehicle fallbacks after the loop closed at {f['loop_closed_at_s']:.6f} s: {f['events']}"]
        out += [f"  {e['start']:.6f} .. " + ("end of log" if e["end"] is None else f"{e['end']:.6f} s")
                for e in f["episodes"][:LISTED_EPISODES]]
    b = r.get("bus_load")
    if b is not None and b["span_s"] is not None:
        fd = f"; {b['fd_frames']} CAN FD frames, data phase at {b['data_bitrate']} bit/s" if b["fd_frames"] else ""
        if b["mean"] is None:
            load = ": one frame, no span to measure a load over"
        elif b["peak"] is None:
            load = (f": mean {b['mean'] * 100:.2f} % over the log's {_span(b['span_s'])}; no {b['window_s']:g} s "
                    f"window (they start at multiples of {b['window_s']:g} s) lies wholly in it: no peak (--window "
                    "sets shorter ones)")
        else:
            load = (f" in {b['window_s']:g} s windows: mean {b['mean'] * 100:.2f} % over the log's "
                    f"{_span(b['span_s'])}, peak {b['peak'] * 100:.2f} % (window at {b['peak_window_start_s']:.3f} s)")
        out += ["", f"bus load at {b['bitrate']} bit/s{load}{fd}"]
    alerts = r.get("intrusion", {}).get("alerts", [])
    out += ["", f"intrusion checks: {len(alerts)} findings"] + [f"  {a}" for a in alerts]
    v = r.get("verdict")
    if v is not None:
        word = "PASS" if v["passed"] else "FAIL"
        rows = [{"check": c["name"], "value": _value(c["value"], c["unit"]),
                 "limit": f"{c['relation']} {_value(c['limit'], c['unit'])}", "result": c["status"],
                 "why": c["message"]} for c in v["checks"]]
        table = format_table(rows, ["check", "value", "limit", "result", "why"])
        skipped = sum(c["status"] == "skipped" for c in v["checks"])
        if skipped:  # a pass that did not judge everything says so where the word is
            word += f" ({skipped} of {len(v['checks'])} checks skipped: the log cannot tell)"
        out += ["", f"verdict: {word}"] + [f"  {line}" for line in table.splitlines()]
    out += [f"note: {n}" for n in r["notes"]]
    return "\n".join(out)


# -- plot -----------------------------------------------------------------------------------------------------
def _plot(args: argparse.Namespace) -> int:
    reader, db, _, _ = _open(args)
    series = resolve_signals(db, args.signals)
    t0 = collect(series, _filtered(reader, args.channel))
    if not any(s.t for s in series):
        _report_problems(reader, args.strict)
        raise InputError(f"{reader.path}: no frame carries {', '.join(s.label for s in series)}")
    plot_series(series, t0, args.output, f"canhil trace plot: {reader.path}")
    for s in series:
        print(f"{s.label}: {len(s.t)} samples")
    print(f"wrote {args.output}")
    return _report_problems(reader, args.strict)
