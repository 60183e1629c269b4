"""The view's server process and the two pipes between it and the loop (or a replay).

Rows go to the server as JSON lines on a pipe the loop writes without blocking: what the server has not taken
yet waits in a backlog of at most :data:`MAX_BACKLOG` bytes, and a row that does not fit is dropped and counted.
So a stalled server or browser costs the loop nothing but a failed ``write``. Controls come back as JSON lines
on a second pipe that the loop reads without blocking when its tap runs.

The server listens on loopback unless a host is given; the controls need a token made here and printed on the
terminal (as Jupyter does), so a browser opened without it watches only.
"""

from __future__ import annotations

import base64
import json
import math
import os
import select
import sys
import time
from array import array
from typing import Any

from canhil.errors import InputError, ViewError

LOOPBACK = "127.0.0.1"
MAX_BACKLOG = 4 << 20  # bytes waiting for the server; beyond this rows are dropped, the loop never waits
READY_TIMEOUT_S = 300.0  # the server imports aiohttp: seconds on a loaded host, minutes under emulation (QEMU/TCG)
FLUSH_S = 0.05  # wall seconds between batches to the server (and between looks for controls)
SUMMARY_S = 1.0  # wall seconds between summaries so far
PAUSE_POLL_S = 0.05  # how often a paused replay looks for its resume
TOKEN_ENV = "CANHIL_VIEW_TOKEN"  # the token reaches the server in its environment, not on its command line


def parse_address(text: str) -> tuple[str, int, bool]:
    """``[HOST:]PORT`` as (host, port, host given); port 0 takes a free one."""
    host, sep, port = text.rpartition(":")
    explicit = bool(sep)
    if not sep:
        host = LOOPBACK
    host = host.strip("[]")
    if explicit and not host:
        raise InputError(f"--view {text!r}: expected [HOST:]PORT, e.g. 8050 or 127.0.0.1:8050")
    try:
        number = int(port)
    except ValueError:
        raise InputError(f"--view {text!r}: the port must be a whole number, e.g. 8050") from None
    if not 0 <= number <= 65535:
        raise InputError(f"--view {text!r}: the port must be within 0..65535 (0: any free port)")
    return host, number, explicit


def is_loopback(host: str) -> bool:
    import ipaddress  # only a view's start needs it (as the other modules below: a run without --view pays none)

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def pack(values: array) -> str:
    """Rows of floats for the pipe: the base64 of their bytes (NaN: no value). JSON's text of a float cost the
    loop 1.5 µs, eighteen microseconds a row, more than the rest of the tap together."""
    return base64.b64encode(values.tobytes()).decode("ascii")


def unpack(text: str, width: int) -> list[tuple[float | None, ...]]:
    """:func:`pack`'s rows of ``width`` floats, NaN as None."""
    values = array("d", base64.b64decode(text))
    return [tuple(None if v != v else v for v in values[i:i + width]) for i in range(0, len(values), width)]


def _finite(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None: JSON has no such numbers and a browser refuses them."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def dumps(obj: Any) -> bytes:
    """One JSON line (no NaN: see :func:`_finite`)."""
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=float)
    except ValueError:
        text = json.dumps(_finite(obj), separators=(",", ":"), default=float)
    return text.encode() + b"\n"


class Link:
    """The loop's ends of the pipes: rows out (never blocking, bounded backlog), controls in."""

    def __init__(self, out_fd: int, in_fd: int | None) -> None:
        self.out_fd, self.in_fd = out_fd, in_fd
        os.set_blocking(out_fd, False)
        if in_fd is not None:
            os.set_blocking(in_fd, False)
        self._backlog = bytearray()
        self._partial = b""
        self.dropped = 0  # messages that found the backlog full
        self.broken = False  # the server went away

    def send(self, obj: Any) -> bool:
        """Queue one message and write what the pipe takes now; False when it was dropped."""
        self.flush()  # first what waits: it makes room, or finds the server gone
        if self.broken:
            return False
        data = dumps(obj)
        if len(self._backlog) + len(data) > MAX_BACKLOG:
            self.dropped += 1
            return False
        self._backlog += data
        self.flush()
        return True

    def final(self, summary: dict[str, Any]) -> None:
        """The command's own summary at the end of the run, on a line of its own (a child that wrote to the
        same pipe may have left a partial line), and wait until the server has it."""
        if not self.broken:
            self._backlog += b"\n"
        self.send({"final": summary})
        self.drain()

    def flush(self) -> None:
        """Write as much of the backlog as the pipe takes without waiting."""
        if not self._backlog or self.broken:
            return
        try:
            n = os.write(self.out_fd, self._backlog)
        except BlockingIOError:
            return
        except OSError:  # the server ended: the loop goes on without it
            self.broken = True
            self._backlog.clear()
            return
        del self._backlog[:n]

    def drain(self, timeout_s: float = 5.0) -> None:
        """Wait (at most ``timeout_s``) until the server has taken the whole backlog: at the end of a run."""
        deadline = time.monotonic() + timeout_s
        while self._backlog and not self.broken:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            select.select([], [self.out_fd], [], min(left, 0.1))
            self.flush()

    def receive(self) -> list[dict[str, Any]]:
        """The control messages that have arrived (none waits)."""
        if self.in_fd is None:
            return []
        try:
            chunk = os.read(self.in_fd, 65536)
        except (BlockingIOError, OSError):
            return []
        if not chunk:
            return []
        *lines, self._partial = (self._partial + chunk).split(b"\n")
        out = []
        for line in lines:
            try:
                msg = json.loads(line)
            except ValueError:
                continue  # the server writes only whole JSON lines: nothing else to do with a bad one
            if isinstance(msg, dict):
                out.append(msg)
        return out

    def close(self) -> None:
        for fd in (self.out_fd, self.in_fd):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass

    @classmethod
    def from_fds(cls, text: str) -> Link:
        """The ends a parent passed down (``--view-fds OUT,IN``, see :meth:`ViewServer.child_fds`)."""
        try:
            out_fd, in_fd = (int(x) for x in text.split(","))
            os.fstat(out_fd)
            os.fstat(in_fd)
        except (ValueError, OSError):
            raise InputError(f"--view-fds {text!r}: expected two open file descriptors OUT,IN") from None
        return cls(out_fd, in_fd)


class ViewServer:
    """The server process (``python -m canhil.view.server``) and the loop's link to it.

    Started before the run, so that a taken port is an error before anything runs; it serves until
    :meth:`close` (after :meth:`hold`, which keeps the finished run on the page)."""

    def __init__(self, address: str, command: str, *, controls: bool = True) -> None:
        import importlib.util
        import secrets
        import subprocess

        host, port, explicit = parse_address(address)
        if importlib.util.find_spec("aiohttp") is None:
            raise ViewError("--view needs the view extra (its server, aiohttp): pip install 'canhil[view]'")
        self.command = command
        self.token = secrets.token_urlsafe(18)
        rows_r, rows_w = os.pipe()
        ctl_r, ctl_w = os.pipe()
        env = dict(os.environ, **{TOKEN_ENV: self.token if controls else ""})
        argv = [sys.executable, "-m", "canhil.view.server", "--host", host, "--port", str(port),
                "--rows-fd", str(rows_r), "--controls-fd", str(ctl_w)]
        try:
            self.process = subprocess.Popen(argv, pass_fds=(rows_r, ctl_w), stdin=subprocess.DEVNULL,
                                            stdout=subprocess.PIPE, env=env,
                                            start_new_session=True)  # Ctrl-C is the command's to handle
        finally:
            os.close(rows_r)
            os.close(ctl_w)
        self.link = Link(rows_w, ctl_r)
        try:
            bound = self._wait_ready(address)
        except BaseException:
            self.close()
            raise
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{bound}/"
        say = f"canhil {command}: "
        lines = [f"{say}live view at {self.url} (watch only)"]
        if controls:
            lines.append(f"{say}live view with controls at {self.url}?token={self.token}")
        if explicit and not is_loopback(host):
            lines.append(f"{say}warning: the live view listens on {host}:{bound}, not only on this machine: "
                         "anyone who reaches it can watch the run (the controls still need the token)")
        sys.stderr.write("\n".join(lines) + "\n")
        sys.stderr.flush()

    def _wait_ready(self, address: str) -> int:
        """The port the server bound, once it says it listens; its one-line error if it cannot."""
        out = self.process.stdout
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ViewError(f"--view {address}: the view's server did not start within {READY_TIMEOUT_S:.0f} s")
            ready, _, _ = select.select([out], [], [], min(left, 0.5))
            if ready:
                line = out.readline().decode(errors="replace").strip()
                if line.startswith("ready "):
                    return int(line.split()[1])
                if line.startswith("error "):
                    raise ViewError(f"--view {address}: {line[6:]}")
                if not line and self.process.poll() is not None:
                    raise ViewError(f"--view {address}: the view's server exited with status "
                                    f"{self.process.returncode} before it listened")

    def child_fds(self) -> tuple[str, tuple[int, int]]:
        """``--view-fds`` for a child process that runs the loop, and the descriptors it must inherit
        (``pass_fds``)."""
        return f"{self.link.out_fd},{self.link.in_fd}", (self.link.out_fd, self.link.in_fd)

    def hold(self, linger_s: float | None) -> None:
        """Keep the finished run on the page: ``linger_s`` seconds, or (None) until SIGINT/SIGTERM."""
        import signal
        import threading

        if linger_s is not None and linger_s <= 0:
            return
        until = "until Ctrl-C" if linger_s is None else f"for {linger_s:g} s"
        sys.stdout.flush()
        sys.stderr.write(f"canhil {self.command}: the run is over; the live view stays at {self.url} {until}\n")
        sys.stderr.flush()
        stop = threading.Event()
        previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            stop.wait(linger_s)
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    def close(self) -> None:
        """End the server: it ends when its rows pipe closes."""
        import subprocess

        self.link.close()
        try:
            self.process.wait(10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()
