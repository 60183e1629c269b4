"""The view's server: a process of its own (``python -m canhil.view.server``), never the loop's.

aiohttp serves the page and its vendored scripts from ``static/``, and the same data for scripts:

- ``GET /api/summary``: the run's summary so far, with the keys of the command's ``--json`` summary (the
  command's own summary once the run is over: ``final`` in ``/api/state`` says which);
- ``GET /api/series?since=N&delays_since=M``: the 10 ms rows after row N and the loop delays after delay M
  (``-1``: from the start), as columns;
- ``GET /api/state``: the run's description, pause, the actions taken, the loop-delay histogram;
- ``POST /api/control`` (JSON): a control for the loop, with the token in the ``X-Canhil-Token`` header.
  Without the right token: 403. A custom header cannot be sent by another site's page without a CORS
  preflight, which this server never grants, so a page elsewhere cannot drive the loop either.

It reads the loop's messages from the rows pipe and ends when that pipe closes.
"""

from __future__ import annotations

import argparse
import asyncio
import hmac
import json
import os
import sys
from pathlib import Path
from typing import Any

from aiohttp import web

from canhil.view.link import TOKEN_ENV, dumps
from canhil.view.store import RunStore

STATIC = Path(__file__).resolve().parent / "static"
MAX_CONTROL_BYTES = 4096
CONTROLS = ("fault", "attack", "load", "pause")


def _json(obj: Any, status: int = 200) -> web.Response:
    return web.Response(body=dumps(obj), status=status, content_type="application/json",
                        headers={"Cache-Control": "no-store"})


def _after(request: web.Request, name: str) -> int:
    text = request.query.get(name, "-1")
    try:
        return max(-1, int(text))
    except ValueError:
        raise web.HTTPBadRequest(text=f"{name} must be a whole number, got {text!r}") from None


class ViewApp:
    """The routes over one :class:`RunStore`; controls go to ``controls_fd``."""

    def __init__(self, store: RunStore, token: str, controls_fd: int | None) -> None:
        self.store, self.token, self.controls_fd = store, token, controls_fd
        self.app = web.Application(client_max_size=MAX_CONTROL_BYTES)
        self.app.add_routes([
            web.get("/", self.index),
            web.get("/favicon.ico", self.no_icon),
            web.get("/api/summary", self.summary),
            web.get("/api/series", self.series),
            web.get("/api/state", self.state),
            web.post("/api/control", self.control),
            web.static("/static", STATIC),
        ])

    async def index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def no_icon(self, request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def summary(self, request: web.Request) -> web.Response:
        return _json(self.store.summary)

    async def series(self, request: web.Request) -> web.Response:
        store = self.store
        return _json({"rows": store.rows.columnar(_after(request, "since")),
                      "delays": store.delays.columnar(_after(request, "delays_since"))})

    async def state(self, request: web.Request) -> web.Response:
        state = self.store.state()
        state["controls"] = bool(self.token) and self._authorised(request.query.get("token", ""))
        return _json(state)

    def _authorised(self, given: str) -> bool:
        return bool(self.token) and hmac.compare_digest(given.encode(), self.token.encode())

    async def control(self, request: web.Request) -> web.Response:
        if not self._authorised(request.headers.get("X-Canhil-Token", "")):
            return _json({"error": "the controls need the token printed on the terminal"}, 403)
        if self.store.final or self.controls_fd is None:
            return _json({"error": "the run is over: nothing to control"}, 409)
        try:
            msg = await request.json()
        except (ValueError, UnicodeDecodeError):
            return _json({"error": "the body must be a JSON object"}, 400)
        if not isinstance(msg, dict) or msg.get("do") not in CONTROLS:
            return _json({"error": f"'do' must be one of {', '.join(CONTROLS)}"}, 400)
        try:
            os.write(self.controls_fd, dumps(msg))
        except BlockingIOError:
            return _json({"error": "the loop has not taken the last controls yet: try again"}, 503)
        except OSError:
            return _json({"error": "the loop has ended"}, 409)
        return _json({"queued": msg}, 202)


async def _read_rows(store: RunStore, fd: int) -> None:
    """Take the loop's messages until the pipe closes."""
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=16 << 20)
    pipe = os.fdopen(fd, "rb", buffering=0)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), pipe)
    while True:
        try:
            line = await reader.readline()
        except ValueError:  # a line above the limit: not the tap's
            store.bad_lines += 1
            continue
        if not line:
            return
        if not line.strip():
            continue
        try:
            msg = json.loads(line)
        except ValueError:  # a partial line of a loop that died mid-write
            store.bad_lines += 1
            continue
        if isinstance(msg, dict):
            store.take(msg)


async def serve(host: str, port: int, rows_fd: int, controls_fd: int | None, token: str) -> None:
    store = RunStore()
    if controls_fd is not None:
        os.set_blocking(controls_fd, False)
    view = ViewApp(store, token, controls_fd)
    runner = web.AppRunner(view.app, access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
    except OSError as exc:
        print(f"error cannot listen on {host}:{port}: {exc.strerror or exc}", flush=True)
        await runner.cleanup()
        sys.exit(1)
    bound = runner.addresses[0][1]  # the port asked for, or the free one port 0 took
    print(f"ready {bound}", flush=True)
    try:
        await _read_rows(store, rows_fd)
    finally:
        await runner.cleanup()


def main() -> None:
    ap = argparse.ArgumentParser(description="the live view's server (started by canhil --view)")
    ap.add_argument("--host", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--rows-fd", type=int, required=True)
    ap.add_argument("--controls-fd", type=int)
    args = ap.parse_args()
    try:
        asyncio.run(serve(args.host, args.port, args.rows_fd, args.controls_fd, os.environ.get(TOKEN_ENV, "")))
    except KeyboardInterrupt:  # Ctrl-C reaches the whole terminal's group: the command ends the view
        pass


if __name__ == "__main__":
    main()
