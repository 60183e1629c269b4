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

from canhil.errors import EcuProcessError
from canhil.pending import signal_received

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


def _wait_ready(proc: subprocess.Popen, ready: Path, what: str, err: Path) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not ready.exists():
        if proc.poll() is not None:
            raise EcuProcessError(f"the {what} ECU exited with status {proc.returncode} before it was ready"
                                  + _reason(err, what))
        if time.monotonic() > deadline:
            proc.kill()
            raise EcuProcessError(f"the {what} ECU was not ready after {READY_TIMEOUT_S:.0f} s")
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


def _wait_first(*procs: subprocess.Popen) -> subprocess.Popen:
    """Wait until one of the children ends (an ECU that fails must end the run, not leave the other alone)."""
    while True:
        for proc in procs:
            if proc.poll() is not None:
                return proc
        time.sleep(0.02)


def _spawn(argv: list[str], err: Path, pass_fds: tuple[int, ...] = ()) -> subprocess.Popen:
    """A child whose stderr goes to ``err``: its error line becomes this process's, the rest is relayed."""
    with err.open("wb") as sink:
        return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=sink, pass_fds=pass_fds)


def _reason(err: Path, role: str) -> str:
    """The child's own one-line error (``canhil ROLE: error: ...``) without its prefix, or nothing."""
    prefix = f"canhil {role}: error: "
    lines = [line for line in _lines(err) if line.startswith(prefix)]
    return f": {lines[-1][len(prefix):]}" if lines else ""


def _relay(err: Path, role: str) -> None:
    """What a child said on stderr besides its error line (warnings, real-time settings), on this stderr."""
    for line in _lines(err):
        if not line.startswith((f"canhil {role}: error: ", f"canhil {role}: interrupted")):
            print(line, file=sys.stderr)


def _lines(err: Path) -> list[str]:
    return err.read_text(encoding="utf-8", errors="replace").splitlines() if err.exists() else []


def run_two_processes(vehicle_args: list[str], controller_args: list[str],
                      attackers_args: list[list[str]] = (), vehicle_fds: tuple[int, ...] = ()) -> TwoProcessRun:
    """Run ``canhil controller CONTROLLER_ARGS``, ``canhil attack run ARGS`` for each of ``attackers_args`` and
    ``canhil vehicle VEHICLE_ARGS`` as children.

    The run ends when the vehicle or the controller ends: the vehicle with its scenario, or either of them with
    an error (a lateness error, a bus that went away); the others are then stopped. Raises
    :class:`EcuProcessError` with the failing ECU's one-line error when one of the two fails or a child never
    gets ready, and ``KeyboardInterrupt`` when a signal stopped the run before the vehicle started.
    ``vehicle_fds``: descriptors the vehicle inherits (the pipes of a live view).
    """
    cmd = [sys.executable, "-m", "canhil"]
    with tempfile.TemporaryDirectory(prefix="canhil-run-") as tmp:
        t = Path(tmp)
        err = {role: t / f"{role}.err" for role in ("vehicle", "controller")}
        ctl = _spawn([*cmd, "controller", *controller_args, "--summary", str(t / "controller.json"),
                      "--ready-file", str(t / "controller.ready")], err["controller"])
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
        if signal_received() is not None:  # signalled while canhil run was loading
            forward(signal_received(), None)
        first = ctl
        try:
            try:
                _wait_ready(ctl, t / "controller.ready", "controller", err["controller"])
                for i, args in enumerate(attackers_args):
                    err[f"attacker{i}"] = t / f"attacker{i}.err"
                    attackers.append(_spawn([*cmd, "attack", "run", *args, "--summary", str(t / f"attacker{i}.json"),
                                             "--ready-file", str(t / f"attacker{i}.ready")], err[f"attacker{i}"]))
                    _wait_ready(attackers[-1], t / f"attacker{i}.ready", "attacker", err[f"attacker{i}"])
            except EcuProcessError:
                if interrupted:
                    raise KeyboardInterrupt from None  # stopped before the run began: nothing to summarise
                raise
            veh = _spawn([*cmd, "vehicle", *vehicle_args, "--summary", str(t / "vehicle.json")], err["vehicle"],
                         vehicle_fds)
            first = _wait_first(veh, ctl)  # an attacker that ends (its attack is over) does not end the run
        finally:
            ctl_rc = _stop(ctl, signalled)
            attacker_rcs = [_stop(a, signalled) for a in attackers]
            veh_rc = _stop(veh, signalled) if veh is not None else 0
            for s, h in previous.items():
                signal.signal(s, h)
            for role in err:
                _relay(err[role], "attack" if role.startswith("attacker") else role)
        # the one that ended first is the cause; a child stopped by its partner's failure exits 0 anyway
        order = [("controller", ctl_rc), ("vehicle", veh_rc)]
        if first is veh:
            order.reverse()
        for role, rc in order:
            if interrupted and (rc == -signal.SIGTERM or not (t / "vehicle.json").exists()):
                raise KeyboardInterrupt  # the signal came while a child was starting: nothing to summarise
            if rc != 0:
                raise EcuProcessError(f"the {role} ECU stopped with status {rc}{_reason(err[role], role)}")
        vehicle = json.loads((t / "vehicle.json").read_text())
        controller = json.loads((t / "controller.json").read_text()) if (t / "controller.json").exists() else None
        found = [t / f"attacker{i}.json" for i in range(len(attackers))]
        attacker_summaries = [json.loads(f.read_text()) if f.exists() else None for f in found]
    return TwoProcessRun(vehicle, controller, veh_rc, ctl_rc, interrupted, attacker_summaries, attacker_rcs)
