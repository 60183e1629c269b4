"""Options shared by the ECU subcommands (sim, run, vehicle, controller), and building specs from them."""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canhil.bus.presets import WIRE, get_preset
from canhil.cache import cached, source_digest
from canhil.cli import _common as t
from canhil.cli import _dut
from canhil.cli._common import print_json
from canhil.control.law import LAWS, ControllerFile, default_controller_path, load_controller
from canhil.ecu.faults import KINDS as FAULT_KINDS
from canhil.ecu.faults import FaultPlan
from canhil.ecu.runner import ControllerSpec, VehicleSpec
from canhil.errors import InputError, NotBuiltError, ParseError
from canhil.files import check_writable, write_text
from canhil.vehicle.manoeuvres import MANOEUVRES, get_manoeuvre
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import parse_plant

if TYPE_CHECKING:
    from canhil.secure.keys import KeyFile


def add_network(p: argparse.ArgumentParser) -> None:
    """``--network`` and ``--dbc``: every command that runs or analyses the loop takes both."""
    p.add_argument("--network", type=Path, metavar="FILE.toml",
                   help="network map: which message and signal of your DBC plays each role of the loop (default: "
                        "the packaged canhil.toml on canhil.dbc)")
    p.add_argument("--dbc", metavar="DBC", help="DBC of the network instead of the map's (default: the map's, "
                                                "the packaged canhil.dbc)")


def add_common(p: argparse.ArgumentParser) -> None:
    add_network(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--summary", type=Path, metavar="FILE.json", help="also write the summary to this file")


def add_vehicle(p: argparse.ArgumentParser, *, wire: bool = False) -> None:
    """The vehicle ECU's options; ``wire``: ``--bus wire`` (a real bus's own timing) is one of the choices."""
    what = (f"bus preset: ideal, loaded or one of --presets; or {WIRE} for the real bus's own timing (no "
            "emulation)") if wire else "bus preset: ideal, loaded or one of --presets"
    p.add_argument("--bus", default="loaded", metavar="PRESET", help=f"{what} (default: loaded)")
    p.add_argument("--presets", type=Path, metavar="FILE.toml", help="extra bus presets")
    p.add_argument("--scenario", default="slc", help=f"manoeuvre: {', '.join(MANOEUVRES)} (default: slc)")
    t.add_plant(p)
    p.add_argument("--mu", type=t.friction, help="road friction (default: the scenario's)")
    p.add_argument("--duration", type=t.duration, metavar="S", help="run length (default: the scenario's)")
    p.add_argument("--trace", type=Path, metavar="FILE.log", help="write the emulated wire as a candump -L log")
    p.add_argument("--vehicle-fault", action="append", default=[], metavar="MSG:KIND:T0-T1",
                   help="make the vehicle ECU corrupt its own frames of MSG from T0 to T1 s (kinds: "
                        f"{' '.join(FAULT_KINDS)}; repeatable)")


def add_secoc(p: argparse.ArgumentParser, *, payload_counts: bool = False) -> None:
    p.add_argument("--secoc", type=Path, metavar="KEYS.toml",
                   help="secure the command with SecOC (CAN FD frame), keys from this file")
    if payload_counts:  # canhil run --attack tells the controller's commands from forged ones with these
        p.add_argument("--payload-counts", action="store_true", help=argparse.SUPPRESS)


def add_attack(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--attack", action="append", default=[], metavar="KIND:T0-T1[:k=v,...]", help=what)


def add_controller_file(p: argparse.ArgumentParser, *, required: bool = False, what: str = "",
                        default: str = "(default: hinf)", dut: bool = True) -> None:
    """``--controller``/``--law`` (and, where the controller ECU runs, ``--controller-py``); without ``dut`` (the
    vehicle ECU alone) ``--u-max`` instead, for a controller it did not build. ``default`` says what happens
    without any of them (required: one must be given)."""
    g = p.add_mutually_exclusive_group(required=required)
    if required:
        default = "(one of --controller, --law and --controller-py is required)"
    if dut:
        g.add_argument("--controller", type=Path, metavar="FILE.json|FILE.fmu",
                       help="controller file (canhil synth), or a co-simulation FMU (FMI 2.0/3.0)" + what)
    else:
        g.add_argument("--controller", type=Path, metavar="FILE.json", help="controller file (canhil synth)" + what)
    g.add_argument("--law", help=f"packaged controller: {', '.join(LAWS)} {default}")
    if dut:
        g.add_argument("--controller-py", metavar="FILE.py:NAME",
                       help="your controller: a class (called with no arguments) or a factory in FILE.py whose "
                            "object has period_s and step(t_s, inputs) (see canhil.hil)")
        p.add_argument("--fmu-map", type=Path, metavar="FILE.toml",
                       help="how the FMU's variables map to the DBC's signals (default: by name)")
    else:
        g.add_argument("--u-max", type=t.force, metavar="N",
                       help="the front-force limit of the controller under test (N): the vehicle counts the "
                            "commands above it and judges its oscillation against it")
    p.add_argument("--unverified", action="store_true",
                   help="run a controller file without re-verifying its gains (every summary says so)")


def add_controller(p: argparse.ArgumentParser, *, required: bool = False) -> None:
    add_controller_file(p, required=required)
    p.add_argument("--period", type=t.period, metavar="S", help="controller task period (default: DBC cycle)")
    p.add_argument("--offset", type=t.offset, metavar="S",
                   help="controller task phase after its start (default: 0.001)")
    p.add_argument("--event-triggered", action="store_true", help="compute on every valid sensor frame")
    p.add_argument("--controller-fault", action="append", default=[], metavar="MSG:KIND:T0-T1",
                   help="make the controller ECU corrupt its own frames of MSG from T0 to T1 s (kinds: "
                        f"{' '.join(FAULT_KINDS)}; repeatable)")


def refuse_view_on_wire(args: argparse.Namespace, spec: VehicleSpec) -> None:
    """The live view draws the emulated bus (its load, its frames' times): on the wire there is none to draw."""
    if spec.preset is None and (getattr(args, "view", None) is not None or getattr(args, "view_fds", None)):
        raise NotBuiltError(f"the live view (--view) shows the emulated bus: it is not built for --bus {WIRE}")


def vehicle_spec(args: argparse.Namespace, *, wire: bool = False) -> VehicleSpec:
    """The vehicle's spec from its options; ``wire``: ``--bus wire`` means no preset (the real bus's timing)."""
    scenario = get_manoeuvre(args.scenario)
    if args.mu is not None:
        scenario = scenario.replace(mu=args.mu)
    preset = None if wire and args.bus == WIRE else get_preset(args.bus, args.presets)
    spec = VehicleSpec(scenario=scenario, preset=preset,
                       faults=FaultPlan.parse(args.vehicle_fault), trace=args.trace,
                       duration_s=args.duration, secoc=key_file(args),
                       payload_counts=getattr(args, "payload_counts", False),
                       plant=parse_plant(args.plant, args.plant_map))
    if getattr(args, "u_max", None) is not None:
        spec.u_max = args.u_max
    elif _dut.load_dut(args) is not None:
        spec.u_max = _dut.load_dut(args).u_max
    elif args.controller is not None or args.law is not None:
        spec.u_max = controller_file(args).u_max  # the limit of the controller the vehicle runs with
    if _dut.wants_verdict(args) or getattr(args, "series_file", None) is not None:
        spec.record = True  # the verdict's oscillation and loop-closed checks read the 1 ms series
    return spec


def controller_file(args: argparse.Namespace) -> ControllerFile:
    """The controller file ``--controller`` or ``--law`` names (default: the packaged hinf)."""
    if _dut.is_fmu(args.controller) and not hasattr(args, "controller_py"):
        raise InputError(f"--controller {args.controller}: the vehicle ECU does not run an FMU; give it the "
                         "FMU's front-force limit with --u-max N")
    path = args.controller if args.controller is not None else default_controller_path(args.law or "hinf")
    controller = load_controller(path)
    if not args.unverified:
        _reverify(controller, path)
    return controller


def controller_spec(args: argparse.Namespace) -> ControllerSpec:
    dut = _dut.load_dut(args)
    spec = ControllerSpec(controller=controller_file(args) if dut is None else None, period_s=args.period,
                          event_triggered=args.event_triggered, faults=FaultPlan.parse(args.controller_fault),
                          secoc=key_file(args), payload_counts=getattr(args, "payload_counts", False),
                          dut=dut)
    if args.offset is not None:
        spec.offset_s = args.offset
    return spec


def key_file(args: argparse.Namespace) -> KeyFile | None:
    """The ``--secoc`` key file, read once however many ECUs of the command use it."""
    if getattr(args, "secoc", None) is None:
        return None
    if getattr(args, "_key_file", None) is None:  # canhil run only checks it: each of its ECU processes warns
        args._key_file = t.read_key_file(args.secoc, args.command, warn=args.command != "run")
    return args._key_file


def check_outputs(args: argparse.Namespace) -> None:
    """Before any work: the files this run will write can be written."""
    for attr, what in (("summary", "summary"), ("trace", "trace"), ("junit", "JUnit report")):
        path = getattr(args, attr, None)
        if path is not None:
            check_writable(path, what)


def _reverify(controller: ControllerFile, path: Path) -> None:
    """Refuse a controller file whose gains do not match its certificate and verification.

    A content that passed is remembered in the on-disk cache, keyed by the content and by the source of the
    code that checks it, so the next start needs neither the check nor numpy; any other content is checked.
    """
    def check() -> bool:
        # The one function-local import of canhil modules: these load numpy (and the design model), which a
        # start whose controller file is already known to pass must not pay for.
        from canhil.control.model import DesignPlant
        from canhil.control.reverify import reverify
        from canhil.vehicle.afi import design_model

        m = design_model(VehicleParams.from_dict(controller.vehicle))
        reverify(controller, DesignPlant(m.Aa, m.Ba, m.Ea, m.Fa, m.Bwa, m.Ca))
        return True

    content = hashlib.sha256(json.dumps(controller.to_dict(), sort_keys=True).encode()).hexdigest()
    try:
        cached("verified-controller", (content, source_digest("control", "vehicle")), check)
    except InputError as exc:
        raise ParseError(f"{exc} (--unverified runs it anyway)", path=path) from None


def emit_summary(summary: dict[str, Any], args: argparse.Namespace, text: str) -> None:
    """Print the summary (text or JSON) and write it to ``--summary`` if asked."""
    if getattr(args, "unverified", False):
        summary["controller_verified"] = False
        text += "\n  controller file NOT re-verified (--unverified): its gains may not be what was certified"
    if args.summary is not None:
        write_text(args.summary, json.dumps(summary, indent=2, default=float) + "\n", "summary")
    if args.json:
        print_json(summary)
    else:
        print(text)


def _limit(s: dict[str, Any]) -> str:
    u_max = s.get("u_max_n")
    return "unknown (no --controller/--law)" if u_max is None else f"{u_max:.0f} N"


def _bus_line(s: dict[str, Any]) -> str:
    """The bus and whose timing the loop saw: the emulated preset's, or the real bus's own."""
    bus = s.get("bus", {})
    if s.get("bus_timing") == WIRE:
        return f"bus {bus.get('name', '?')}: the wire's own timing, no emulation"
    rate = bus.get("bitrate")
    return f"bus {bus.get('name', '?')}" + (f": emulated at {rate / 1e3:g} kbit/s" if rate else "")


def summary_text(s: dict[str, Any]) -> str:
    """A short readable account of a run."""
    return "\n".join([_run_text(s), *_dut.fault_lines(s)])


def _run_text(s: dict[str, Any]) -> str:
    d = s.get("loop_delay_s", {})
    law = f", law {s['law']}" if s.get("law") else ""  # the vehicle ECU alone does not know the controller
    plant = f", plant {s['plant']}" if s.get("plant", "st") != "st" else ""
    lines = [
        f"scenario {s.get('scenario', '?')}{law}{plant}, {_bus_line(s)} ({s.get('mode', '?')}, "
        f"{s.get('duration_s', 0):.3g} s)",
        f"  yaw-rate error RMS {s['rms_yaw_error_deg_s']:.3f} deg/s, peak {s['peak_yaw_error_deg_s']:.3f} deg/s",
        f"  |Fyf| max {s['max_abs_fyf_n']:.1f} N (demand max {_newtons(s['max_abs_fyf_demand_n'])}, "
        f"limit {_limit(s)}), {s['commands_applied']} commands applied, {_saturated(s['saturated_fraction'])}",
    ]
    if s.get("commands_over_limit"):
        lines.append(f"  {s['commands_over_limit']} applied commands exceeded the controller's limit")
    measured = "" if s.get("loop_delay_measure", "echo") == "echo" else \
        " (from the newest sample delivered before the command: the command has no echo)"
    wire = s.get("bus_timing") == WIRE
    if d.get("count"):
        ends = "command received (its receive timestamp)" if wire else "command in effect"
        lines.append(f"  loop delay (sampling -> {ends}) min {1e3 * d['min_s']:.2f} ms, median "
                     f"{1e3 * d['median_s']:.2f} ms, p99 {1e3 * d['p99_s']:.2f} ms, max {1e3 * d['max_s']:.2f} ms "
                     f"over {d['count']} commands{measured}")
    else:
        lines.append("  loop delay: no command took effect")
    late = s.get("apply_lateness_s", {})
    if wire and late.get("count"):
        lines.append(f"  commands handled after their receipt: median {1e3 * late['median_s']:.3f} ms, "
                     f"max {1e3 * late['max_s']:.3f} ms (this host's share, not in the loop delay)")
    if s.get("unstamped_commands"):
        lines.append(f"  {s['unstamped_commands']} commands had a receive timestamp off this host's clock: their "
                     "loop delay ends when they were handled")
    load = s.get("bus_load", {})
    if load:
        lines.append(f"  bus load mean {100 * load.get('mean', 0):.1f} %, peak {100 * load.get('peak', 0):.1f} %")
    budget, tau = s.get("loop_delay_budget"), s.get("tau_max_s")
    if budget is not None and tau is not None:
        worst = "unbounded" if budget["total_s"] is None else f"{1e3 * budget['total_s']:.2f} ms"
        observed = f"{1e3 * d['max_s']:.2f} ms" if d.get("count") else "none"
        real = s.get("real_loop_margin_s")
        verified = "" if real is None else f", real-loop margin {1e3 * real:.1f} ms"
        lines.append(f"  analytical worst case {worst} (sensor + sampling + command), observed max {observed}, "
                     f"designed for tau_max {1e3 * tau:.1f} ms{verified}")
    lines += lateness_lines(s)
    lines += _fmu_plant_lines(s)
    event = s.get("plant_event")
    if event:
        lines.append(f"  the plant left its valid range at t = {event['t_s']:.4f} s: {event['what']}; the run "
                     "ended there")
    e2e = s.get("e2e_errors", {})
    n_e2e = _total(e2e)  # by side, message and kind once merged; by message and kind in one ECU's summary
    lines.append(f"  E2E errors {n_e2e}, fallback events {s.get('fallback_events', {})}")
    if n_e2e:
        lines.append(f"  E2E errors by kind: {_kinds(e2e)}")
    return "\n".join(lines)


def _newtons(value: float | None) -> str:
    return "not on this network" if value is None else f"{value:.1f} N"


def _saturated(fraction: float | None) -> str:
    return "saturation unknown (no status on this network)" if fraction is None else \
        f"saturated {100 * fraction:.1f} % of them"


def _fmu_plant_lines(s: dict[str, Any]) -> list[str]:
    """What an FMU plant took and gave, and that its road is its own when it takes no friction."""
    variables = s.get("plant_variables")
    if not variables:
        return []
    ins, outs = variables["inputs"], variables["outputs"]
    own = "" if "RoadFriction" in ins else "; it takes no RoadFriction: its road is its own, --mu does not reach it"
    return [f"  the FMU plant takes {', '.join(ins)} and gives {', '.join(outs)}{own}"]


def _total(counts: dict[str, Any]) -> int:
    return sum(_total(v) if isinstance(v, dict) else v for v in counts.values())


def _kinds(e2e: dict[str, Any]) -> str:
    """``LCC_Command at the vehicle: WRONG_CRC 2, REPEATED 1; ...``: the nonzero counts by message and kind, in a
    merged summary (``received_by_vehicle``, ``received_by_controller``) or in one ECU's."""
    sides = {k.removeprefix("received_by_"): v for k, v in e2e.items() if k.startswith("received_by_")}
    by_side = sides if sides else {"": e2e}
    parts = []
    for side, messages in by_side.items():
        for message, kinds in messages.items():
            counts = ", ".join(f"{kind} {n}" for kind, n in kinds.items() if n)
            if counts:
                parts.append(f"{message}{f' at the {side}' if side else ''}: {counts}")
    return "; ".join(parts)


def security_text(s: dict[str, Any]) -> str:
    """What the attackers sent, what the vehicle used, what SecOC rejected."""
    lines = []
    for attack in s.get("attacks", []):
        lines.append(f"  attack {attack['attack']}: {attack['frames_sent']} frames sent")
    used = s.get("commands_used_by_sender", {})
    if s.get("attacks"):
        lines.append(f"  commands used by the vehicle, by real sender: {used}")
    if "secoc" in s:
        lines.append(f"  SecOC accepted {s['secoc']['accepted']}, rejected {s['secoc']['rejected']}")
    if s.get("bus_off_events"):
        lines.append(f"  bus-off events {s['bus_off_events']}")
    return "".join("\n" + line for line in lines)


def lateness_lines(s: dict[str, Any]) -> list[str]:
    """How far behind emulated time a real-time run's events ran (nothing for virtual time)."""
    late = s.get("lateness_s")
    if not late:
        return []
    if not late.get("count"):
        return ["  real time: no event ran"]
    return [f"  real time at scale {s.get('time_scale', 1):g}: events late p50 {1e3 * late['median_s']:.3f} ms, "
            f"p99 {1e3 * late['p99_s']:.3f} ms, max {1e3 * late['max_s']:.3f} ms over {late['count']} events; "
            f"{late['overruns']} overruns ({_bound(late['bound_s'])})"]


def _bound(bound_s: float | None) -> str:
    return "no lateness bound: a controller object's slow steps are its overruns" if bound_s is None else \
        f"bound {1e3 * bound_s:.3g} ms"
