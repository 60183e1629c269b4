"""Both ECUs as two OS processes (``python -m canhil controller`` and ``... vehicle``) on a real interface,
and any attackers (``... attack run``) as more.

The controller is started first, then the attackers, each once the one before is on the bus (it writes a
ready file), then the vehicle; when the vehicle's scenario ends the others get SIGTERM. SIGINT/SIGTERM to
this process are forwarded once to each child, which then stops cleanly with its trace and summary written.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from canhil.errors import TransportError

READY_TIMEOUT_S = 300.0  # python startup is slow under emulation (QEMU/TCG): be patient, but not forever


@dataclass
class TwoProcessRun:
    """What the two children left: their summaries (the controller's may be missing) and exit statuses."""

    vehicle: dict[str, Any]
    controller: dict[str, Any] | None
    vehicle_exit: int
    controller_exit: int
    interrupted: bool
    attackers: list[dict[str, Any] | None] = field(default_factory=list)
    attacker_exits: list[int] = field(default_factory=list)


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


def run_two_processes(vehicle_args: list[str], controller_args: list[str],
                      attackers_args: list[list[str]] = ()) -> TwoProcessRun:
    """Run ``canhil controller CONTROLLER_ARGS``, ``canhil attack run ARGS`` for each of ``attackers_args`` and
    ``canhil vehicle VEHICLE_ARGS`` as children.

    Raises :class:`TransportError` when the vehicle fails, or the controller never gets ready, and
    ``KeyboardInterrupt`` when a signal stopped the run before the vehicle started.
    """
    cmd = [sys.executable, "-m", "canhil"]
    with tempfile.TemporaryDirectory(prefix="canhil-run-") as tmp:
        t = Path(tmp)
        ctl = subprocess.Popen([*cmd, "controller", *controller_args, "--summary", str(t / "controller.json"),
                                "--ready-file", str(t / "controller.ready")], stdout=subprocess.DEVNULL)
        veh = None
        attackers: list[subprocess.Popen] = []
        interrupted = False
        signalled: set[int] = set()
        previous = {s: signal.signal(s, lambda *_: None) for s in (signal.SIGINT, signal.SIGTERM)}

        def forward(signum: int, frame: object) -> None:
            nonlocal interrupted
            interrupted = True
            for child in (veh, ctl, *attackers):
                if child is not None and child.poll() is None and child.pid not in signalled:
                    signalled.add(child.pid)
                    child.send_signal(signal.SIGTERM)

        for s in previous:
            signal.signal(s, forward)
        try:
            try:
                _wait_ready(ctl, t / "controller.ready", "controller")
                for i, args in enumerate(attackers_args):
                    attackers.append(subprocess.Popen([*cmd, "attack", "run", *args, "--summary",
                                                       str(t / f"attacker{i}.json"), "--ready-file",
                                                       str(t / f"attacker{i}.ready")], stdout=subprocess.DEVNULL))
                    _wait_ready(attackers[-1], t / f"attacker{i}.ready", "attacker")
            except TransportError:
                if interrupted:
                    raise KeyboardInterrupt from None  # stopped before the run began: nothing to summarise
                raise
            veh = subprocess.Popen([*cmd, "vehicle", *vehicle_args, "--summary", str(t / "vehicle.json")],
                                   stdout=subprocess.DEVNULL)
            veh_rc = veh.wait()
        finally:
            ctl_rc = _stop(ctl, signalled)
            attacker_rcs = [_stop(a, signalled) for a in attackers]
            if veh is not None:
                veh_rc = _stop(veh, signalled)
            for s, h in previous.items():
                signal.signal(s, h)
        if veh_rc != 0:
            raise TransportError(f"the vehicle ECU exited with status {veh_rc}")
        vehicle = json.loads((t / "vehicle.json").read_text())
        controller = json.loads((t / "controller.json").read_text()) if (t / "controller.json").exists() else None
        found = [t / f"attacker{i}.json" for i in range(len(attackers))]
        attacker_summaries = [json.loads(f.read_text()) if f.exists() else None for f in found]
    return TwoProcessRun(vehicle, controller, veh_rc, ctl_rc, interrupted, attacker_summaries, attacker_rcs)
