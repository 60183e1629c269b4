"""``--view [HOST:]PORT`` and its options, shared by sim, run, vehicle and ``trace view``."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from canhil.cli import _common as t
from canhil.view.link import ViewServer

view_speed = t.number(0.0, 1000.0, unit="x real time")  # 0: unpaced
linger = t.number(0.0, t.MAX_DURATION_S)
bound = t.number(0.0, 3600.0)  # a worst-case loop delay, in seconds (canhil run computes it)


def add_view(p: argparse.ArgumentParser, *, speed: bool = False, default: str | None = None,
             hidden_fds: bool = False) -> None:
    what = "" if default is None else f" (default {default})"
    p.add_argument("--view", metavar="[HOST:]PORT", default=default,
                   help="serve a live view of the run in a browser on PORT (127.0.0.1 unless HOST is given; "
                        f"0: any free port){what}; the terminal shows its address and the token of its controls")
    if speed:
        p.add_argument("--view-speed", type=view_speed, default=1.0, metavar="F",
                       help="play the run in the view at F x real time (default 1; 0: as fast as it runs, shown "
                            "whole when done)")
    p.add_argument("--view-linger", type=linger, metavar="S",
                   help="keep the view up S seconds after the run (default: until Ctrl-C)")
    if hidden_fds:  # canhil run hands its vehicle ECU the pipes of the view it serves
        p.add_argument("--view-fds", help=argparse.SUPPRESS)
        p.add_argument("--view-bound", type=bound, help=argparse.SUPPRESS)


@contextmanager
def serving(args: argparse.Namespace, command: str, *, controls: bool = True) -> Iterator[ViewServer | None]:
    """The view's server for the run when ``--view`` asks for one (None otherwise), ended on the way out."""
    if getattr(args, "view", None) is None:
        yield None
        return
    server = ViewServer(args.view, command, controls=controls)
    try:
        yield server
    finally:
        server.close()


def hold(server: ViewServer | None, args: argparse.Namespace, summary: dict[str, Any] | None = None) -> None:
    """After the run: the command's own summary to the view (when not sent yet), then keep it up."""
    if server is None:
        return
    if summary is not None:
        server.link.final(summary)
    server.hold(args.view_linger)
