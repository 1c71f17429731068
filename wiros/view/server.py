"""The view's server: one local port for the page (``/``), the state as JSON (``/state.json``) and a WebSocket
(``/ws``) that pushes the layers that changed (:meth:`wiros.view.state.ViewState.changed`) every ``push_period_s``.

Stdlib only (asyncio streams, RFC 6455 text frames), in its own thread with its own event loop. A client that goes
away ends its own connection and nothing else; a client that does not read is skipped (``skipped_updates``) once
``MAX_CLIENT_BUFFER`` bytes wait for it, and catches up with the newest layers when it reads again.
"""

from __future__ import annotations

import asyncio
import base64
import errno
import hashlib
import json
import socket
import struct
import threading
from importlib import resources

from wiros.view.errors import ViewError
from wiros.view.state import ViewState

WS_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
MAX_CLIENT_BUFFER = 4 << 20          # bytes queued for one client before its updates are skipped
MAX_REQUEST_BYTES = 16 << 10
MAX_CLIENT_FRAME = 1 << 16           # the page sends nothing but close/pong; anything bigger closes the connection


def page_html() -> str:
    """The page (``wiros/view/page.html``, a packaged file)."""
    return resources.files("wiros.view").joinpath("page.html").read_text(encoding="utf-8")


def ws_frame(payload: bytes, opcode: int = 1) -> bytes:
    """One unmasked, final WebSocket frame (server to client)."""
    n = len(payload)
    if n < 126:
        head = struct.pack("!BB", 0x80 | opcode, n)
    elif n < 1 << 16:
        head = struct.pack("!BBH", 0x80 | opcode, 126, n)
    else:
        head = struct.pack("!BBQ", 0x80 | opcode, 127, n)
    return head + payload


def ws_accept(key: str) -> str:
    """The ``Sec-WebSocket-Accept`` answer to a client's ``Sec-WebSocket-Key``."""
    return base64.b64encode(hashlib.sha1((key + WS_GUID).encode("ascii")).digest()).decode("ascii")


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (0: any free port); :class:`ViewError` saying why it cannot be."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ViewError(f"cannot serve on {host!r}: {exc.strerror or exc}") from exc
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(16)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise ViewError(f"port {port} on {host} is in use (another wiros view?); choose another with --port, "
                            "or --port 0 for a free one") from exc
        raise ViewError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from exc
    sock.setblocking(False)
    return sock


class ViewServer:
    """Serve ``state`` on ``host:port``; :meth:`start` binds (raising :class:`ViewError`) and returns the URL."""

    def __init__(self, state: ViewState, host: str = "127.0.0.1", port: int = 8766,
                 push_period_s: float = 0.25) -> None:
        self.state = state
        self.host, self.port = host, int(port)
        self.push_period_s = float(push_period_s)
        self.page = page_html().encode("utf-8")
        self.clients = 0                 # connected WebSocket clients
        self.clients_total = 0
        self.updates_sent = 0
        self.skipped_updates = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._closing: asyncio.Event | None = None
        self._ready = threading.Event()
        self.error: str | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> str:
        """Bind and serve in a background thread; the page's URL."""
        sock = bind_socket(self.host, self.port)
        self.port = sock.getsockname()[1]
        self._thread = threading.Thread(target=self._run, args=(sock,), name="wiros-view-server", daemon=True)
        self._thread.start()
        self._ready.wait(10)
        if self.error:
            raise ViewError(self.error)
        return self.url

    def stop(self) -> None:
        """Close every connection and the port."""
        if self._loop is not None and self._closing is not None:
            self._loop.call_soon_threadsafe(self._closing.set)
        if self._thread is not None:
            self._thread.join(timeout=5)

    # -- event loop ----------------------------------------------------------------------------------------------
    def _run(self, sock: socket.socket) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve(sock))
        except Exception as exc:  # noqa: BLE001 - reported by start() or stop()
            self.error = f"view server failed: {exc!r}"
            self._ready.set()
        finally:
            loop.close()

    async def _serve(self, sock: socket.socket) -> None:
        self._closing = asyncio.Event()
        server = await asyncio.start_server(self._handle, sock=sock, limit=MAX_REQUEST_BYTES)
        self._ready.set()
        async with server:
            await self._closing.wait()
            server.close()
            for _ in range(20):        # let the WebSocket handlers see the closing flag and say goodbye
                if self.clients == 0:
                    break
                await asyncio.sleep(0.05)

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), timeout=10)
            lines = head.decode("latin-1").split("\r\n")
            method, target = (lines[0].split(" ") + ["", ""])[:2]
            headers = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:] if ln)}
            path = target.split("?", 1)[0]
            if method != "GET":
                await self._respond(writer, 405, "text/plain", b"only GET\n")
            elif path == "/ws" and headers.get("upgrade", "").lower() == "websocket" \
                    and headers.get("sec-websocket-key"):
                await self._websocket(reader, writer, headers["sec-websocket-key"])
            elif path in ("/", "/index.html"):
                await self._respond(writer, 200, "text/html; charset=utf-8", self.page)
            elif path == "/state.json":
                body = json.dumps(self.state.snapshot(), separators=(",", ":")).encode("utf-8")
                await self._respond(writer, 200, "application/json", body)
            else:
                await self._respond(writer, 404, "text/plain", b"not found\n")
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, asyncio.TimeoutError, ConnectionError,
                ValueError):
            pass                                   # a client that went away or spoke nonsense: only its connection
        finally:
            writer.close()
            try:
                await writer.wait_closed()
            except (ConnectionError, OSError):
                pass

    @staticmethod
    async def _respond(writer: asyncio.StreamWriter, code: int, ctype: str, body: bytes) -> None:
        reason = {200: "OK", 404: "Not Found", 405: "Method Not Allowed"}[code]
        writer.write(f"HTTP/1.1 {code} {reason}\r\nContent-Type: {ctype}\r\nContent-Length: {len(body)}\r\n"
                     "Cache-Control: no-store\r\nConnection: close\r\n\r\n".encode("latin-1") + body)
        await writer.drain()

    async def _websocket(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, key: str) -> None:
        writer.write(("HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                      f"Sec-WebSocket-Accept: {ws_accept(key)}\r\n\r\n").encode("latin-1"))
        await writer.drain()
        assert self._closing is not None, "made by _serve before it accepts"
        self.clients += 1
        self.clients_total += 1
        listener = asyncio.ensure_future(self._ws_read(reader, writer))
        closing = asyncio.ensure_future(self._closing.wait())
        sent: dict[str, int] = {}
        seen = -1
        try:
            while not listener.done() and not self._closing.is_set():
                if self.state.version != seen:
                    seen = self.state.version
                    if writer.transport.get_write_buffer_size() > MAX_CLIENT_BUFFER:
                        self.skipped_updates += 1
                        seen = -1                       # try again next period
                    else:
                        changed, versions = self.state.changed(sent)
                        if changed:
                            body = ",".join(f"{json.dumps(k)}:{v}" for k, v in changed.items())
                            writer.write(ws_frame(f'{{"type":"update","layers":{{{body}}}}}'.encode("utf-8")))
                            sent.update(versions)
                            self.updates_sent += 1
                await asyncio.wait([listener, closing], timeout=self.push_period_s,
                                   return_when=asyncio.FIRST_COMPLETED)
            if not writer.is_closing():
                writer.write(ws_frame(struct.pack("!H", 1001), opcode=8))
                await asyncio.wait_for(writer.drain(), timeout=1)
        except (ConnectionError, asyncio.TimeoutError):
            pass
        finally:
            self.clients -= 1
            listener.cancel()
            closing.cancel()

    @staticmethod
    async def _ws_read(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Read the client's frames until it closes: answer pings, ignore data, stop on close, EOF or abuse."""
        try:
            while True:
                b0, b1 = await reader.readexactly(2)
                n = b1 & 0x7F
                if n == 126:
                    n = struct.unpack("!H", await reader.readexactly(2))[0]
                elif n == 127:
                    n = struct.unpack("!Q", await reader.readexactly(8))[0]
                if n > MAX_CLIENT_FRAME:
                    return
                mask = await reader.readexactly(4) if b1 & 0x80 else b"\0\0\0\0"
                data = bytes(c ^ mask[i % 4] for i, c in enumerate(await reader.readexactly(n)))
                opcode = b0 & 0x0F
                if opcode == 8:
                    return
                if opcode == 9:
                    writer.write(ws_frame(data, opcode=10))
        except (asyncio.IncompleteReadError, ConnectionError):
            return


__all__ = ["MAX_CLIENT_BUFFER", "ViewServer", "bind_socket", "page_html", "ws_accept", "ws_frame"]
