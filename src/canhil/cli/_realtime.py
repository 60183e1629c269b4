"""Options of the real-time ECU processes (``canhil vehicle``, ``canhil controller``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from canhil.cli import _common as t

# python-can's virtual interface reaches only buses of the same process: a process on it talks to nobody
ONE_PROCESS = "socketcan; not virtual, which reaches only its own process: canhil sim runs the loop in one"


def add_transport(p: argparse.ArgumentParser, *, lateness_default: str = "three controller periods",
                  interface_help: str = f"python-can interface, e.g. {ONE_PROCESS}") -> None:
    p.add_argument("--interface", required=True, help=interface_help)
    p.add_argument("--channel", required=True, help="channel, e.g. vcan0")
    p.add_argument("--time-scale", type=t.time_scale, default=1.0, metavar="F",
                   help="run F times slower than real time (for slow hosts; default 1)")
    p.add_argument("--max-lateness", type=t.max_lateness, metavar="S",
                   help="stop with an error once an event runs S seconds of emulated time late "
                        f"(default: {lateness_default})")
    p.add_argument("--busy-wait", action="store_true",
                   help="never sleep between events (one core; tighter timing on hosts whose sleeps overshoot)")
    p.add_argument("--ready-file", type=Path, help=argparse.SUPPRESS)  # written once the ECU is on the bus


def add_realtime(p: argparse.ArgumentParser) -> None:
    p.add_argument("--realtime", action="store_true",
                   help="SCHED_FIFO priority, locked memory, a CPU of its own and a zero CPU wake-up latency "
                        "(PM QoS) where Linux permits (what it refuses is reported and the run goes on without it)")


def ready_callback(path: Path | None):
    if path is None:
        return None
    return lambda: path.write_text("ready\n", encoding="utf-8")
