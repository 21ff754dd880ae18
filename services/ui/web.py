"""A small web front for services: one page, one websocket that pushes JSON state.

aiohttp serves the page and the socket on the service's own event loop, on
loopback by default.  Commands from the page arrive as JSON on the same socket;
every state pushed is the service's own, so every open tab shows the same.
"""

from __future__ import annotations

import json
import logging
from importlib import resources
from typing import Awaitable, Callable

from aiohttp import WSMsgType, web

log = logging.getLogger("pcm.web")


def page(name: str) -> str:
    return (resources.files("services.ui") / "static" / name).read_text()


class WebFront:
    """Serves ``page_name`` at / and a websocket at /ws; ``broadcast`` pushes to every client."""

    def __init__(self, page_name: str, on_command: Callable[[dict], Awaitable[None] | None] | None = None,
                 snapshot: Callable[[], dict] | None = None, on_connect: Callable[[], None] | None = None):
        self.page_name = page_name
        self.on_command = on_command
        self.snapshot = snapshot
        self.on_connect = on_connect
        self.clients: set[web.WebSocketResponse] = set()
        self.app = web.Application()
        self.app.router.add_get("/", self._index)
        self.app.router.add_get("/ws", self._socket)
        self.app.router.add_get("/state", self._state)
        self.app.router.add_get("/favicon.ico", self._no_icon)
        self.app.router.add_get("/{script:[a-z_]+\\.js}", self._script)
        self.runner: web.AppRunner | None = None
        self.url = ""
        self.rejected = 0

    async def start(self, host: str = "127.0.0.1", port: int = 0) -> str:
        self.runner = web.AppRunner(self.app, access_log=None)
        await self.runner.setup()
        site = web.TCPSite(self.runner, host, port)
        await site.start()
        bound = site._server.sockets[0].getsockname()  # the port chosen when 0 was asked
        self.url = f"http://{bound[0]}:{bound[1]}/"
        return self.url

    async def stop(self, message: str = "") -> None:
        """Close every socket normally (code 1000, ``message`` as its reason), then the server."""
        for ws in list(self.clients):
            await ws.close(code=1000, message=message.encode())
        if self.runner is not None:
            await self.runner.cleanup()

    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(text=page(self.page_name), content_type="text/html")

    async def _script(self, request: web.Request) -> web.Response:
        """A script the pages share (static/NAME.js)."""
        name = request.match_info["script"]
        if not (resources.files("services.ui") / "static" / name).is_file():
            raise web.HTTPNotFound()
        return web.Response(text=page(name), content_type="application/javascript")

    async def _no_icon(self, request: web.Request) -> web.Response:
        return web.Response(status=204)  # no icon, and no 404 in the browser's console

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self.snapshot() if self.snapshot else {})

    async def _socket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20)
        await ws.prepare(request)
        self.clients.add(ws)
        try:
            if self.on_connect is not None:
                self.on_connect()
            if self.snapshot is not None:
                await ws.send_str(json.dumps(self.snapshot()))
            async for msg in ws:
                if msg.type != WSMsgType.TEXT or self.on_command is None:
                    continue
                try:
                    cmd = json.loads(msg.data)
                    if not isinstance(cmd, dict):
                        raise ValueError("a command is a JSON object")
                    res = self.on_command(cmd)
                    if res is not None:
                        await res
                except (ValueError, TypeError, KeyError) as exc:
                    self.rejected += 1
                    log.warning("rejected command %r: %s", msg.data[:200], exc)
                    await ws.send_str(json.dumps({"error": str(exc)}))
        finally:
            self.clients.discard(ws)
        return ws

    async def broadcast(self, state: dict) -> None:
        text = json.dumps(state)
        for ws in list(self.clients):
            try:
                await ws.send_str(text)
            except (ConnectionError, RuntimeError):
                self.clients.discard(ws)
