"""``canhil run``: the two ECUs as two OS processes on a real interface (SocketCAN ``vcan0``).

The controller is started first and the vehicle once the controller is on the bus; when the vehicle's scenario
ends the controller gets SIGTERM, both summaries are merged and printed. SIGINT/SIGTERM to ``canhil run`` stop
both children cleanly (their traces and summaries are written).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from canhil.cli import _ecu_args as ea
from canhil.cli import _realtime as rt
from canhil.errors import InputError, TransportError

COMMAND = "run"
HELP = "launch the vehicle and controller ECUs as two processes on a real interface (e.g. socketcan vcan0)"

READY_TIMEOUT_S = 300.0  # python startup is slow under emulation (QEMU/TCG): be patient, but not forever


def add_arguments(p: argparse.ArgumentParser) -> None:
    rt.add_transport(p)
    rt.add_realtime(p)
    ea.add_vehicle(p)
    ea.add_controller(p)
    ea.add_common(p)


def _passthrough(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    common = ["--interface", args.interface, "--channel", args.channel, "--time-scale", str(args.time_scale)]
    if args.busy_wait:
        common.append("--busy-wait")
    if args.realtime:
        common.append("--realtime")
    if args.max_lateness is not None:
        common += ["--max-lateness", str(args.max_lateness)]
    if args.dbc:
        common += ["--dbc", args.dbc]
    veh = ["--bus", args.bus, "--scenario", args.scenario]
    for opt, value in (("--presets", args.presets), ("--mu", args.mu), ("--duration", args.duration),
                       ("--trace", args.trace)):
        if value is not None:
            veh += [opt, str(value)]
    for fault in args.vehicle_fault:
        veh += ["--vehicle-fault", fault]
    which = ["--controller", str(args.controller)] if args.controller else ["--law", args.law or "hinf"]
    veh += which
    ctl = [] if args.offset is None else ["--offset", str(args.offset)]
    ctl += which
    ctl += ["--unverified"] if args.unverified else []
    if args.period is not None:
        ctl += ["--period", str(args.period)]
    if args.event_triggered:
        ctl.append("--event-triggered")
    for fault in args.controller_fault:
        ctl += ["--controller-fault", fault]
    return common + veh, common + ctl


def _wait_ready(proc: subprocess.Popen, ready: Path, what: str) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not ready.exists():
        if proc.poll() is not None:
            raise TransportError(f"the {what} ECU exited with status {proc.returncode} before it was ready")
        if time.monotonic() > deadline:
            proc.kill()
            raise TransportError(f"the {what} ECU was not ready after {READY_TIMEOUT_S:.0f} s")
        time.sleep(0.05)


def _stop(proc: subprocess.Popen, signalled: set[int], timeout: float = 30.0) -> int:
    """SIGTERM (once: a second one could land after the child restored its default handler), wait, then kill."""
    if proc.poll() is None and proc.pid not in signalled:
        signalled.add(proc.pid)
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def run(args: argparse.Namespace) -> int:
    if args.interface == "virtual":
        raise InputError("the virtual interface works within one process only: use 'canhil sim' for the whole "
                         "loop in virtual time, or a real interface such as --interface socketcan --channel vcan0")
    ea.check_outputs(args)
    ea.vehicle_spec(args)  # validate scenario, preset and faults before starting anything
    ea.controller_spec(args)
    veh_args, ctl_args = _passthrough(args)
    cmd = [sys.executable, "-m", "canhil"]
    with tempfile.TemporaryDirectory(prefix="canhil-run-") as tmp:
        t = Path(tmp)
        ctl = subprocess.Popen([*cmd, "controller", *ctl_args, "--summary", str(t / "controller.json"),
                                "--ready-file", str(t / "controller.ready")], stdout=subprocess.DEVNULL)
        veh = None
        interrupted = False
        signalled: set[int] = set()
        previous = {s: signal.signal(s, lambda *_: None) for s in (signal.SIGINT, signal.SIGTERM)}

        def forward(signum: int, frame: object) -> None:
            nonlocal interrupted
            interrupted = True
            for child in (veh, ctl):
                if child is not None and child.poll() is None and child.pid not in signalled:
                    signalled.add(child.pid)
                    child.send_signal(signal.SIGTERM)

        for s in previous:
            signal.signal(s, forward)
        try:
            try:
                _wait_ready(ctl, t / "controller.ready", "controller")
            except TransportError:
                if interrupted:
                    raise KeyboardInterrupt from None  # stopped before the run began: nothing to summarise
                raise
            veh = subprocess.Popen([*cmd, "vehicle", *veh_args, "--summary", str(t / "vehicle.json")],
                                   stdout=subprocess.DEVNULL)
            veh_rc = veh.wait()
        finally:
            ctl_rc = _stop(ctl, signalled)
            if veh is not None:
                veh_rc = _stop(veh, signalled)
            for s, h in previous.items():
                signal.signal(s, h)
        if veh_rc != 0:
            raise TransportError(f"the vehicle ECU exited with status {veh_rc}")
        vehicle = json.loads((t / "vehicle.json").read_text())
        controller = json.loads((t / "controller.json").read_text()) if (t / "controller.json").exists() else None
    from canhil.ecu.runner import merge_summaries

    summary = merge_summaries(vehicle, controller)
    summary["processes"] = {"vehicle_exit": veh_rc, "controller_exit": ctl_rc}
    summary["law"] = controller.get("law") if controller else None
    ea.emit_summary(summary, args, ea.summary_text(summary))
    return 130 if interrupted else 0
