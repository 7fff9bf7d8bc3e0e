"""Serving the viewer with uvicorn: in the foreground (`cell view`) or on a thread beside a run
(`cell run --view`). The socket is bound here first, so a port in use is one clear error."""

from __future__ import annotations

import errno
import logging
import socket
import threading
from dataclasses import dataclass, field

logger = logging.getLogger(__name__)

LOCALHOST = "127.0.0.1"


class PortInUseError(OSError):
    pass


@dataclass
class ViewerServer:
    """`state` is a `cell.viewer.app.ViewerState`."""

    state: object
    host: str = LOCALHOST
    port: int = 8765
    _socket: socket.socket | None = field(default=None, repr=False)
    _server: object | None = field(default=None, repr=False)
    _thread: threading.Thread | None = field(default=None, repr=False)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def bind(self) -> None:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(exc.errno, f"port {self.port} on {self.host} is in use; pick another with --port") from None
            raise OSError(exc.errno, f"cannot listen on {self.host}:{self.port}: {exc.strerror}") from None
        sock.listen(64)
        self.port = sock.getsockname()[1]
        self._socket = sock

    def _uvicorn(self) -> object:
        import uvicorn

        from cell.viewer.app import ViewerState, create_app

        assert isinstance(self.state, ViewerState)
        config = uvicorn.Config(create_app(self.state), log_level="warning", access_log=False, lifespan="off")
        return uvicorn.Server(config)

    def serve_forever(self) -> None:
        """Until Ctrl-C (uvicorn handles it and returns)."""
        if self._socket is None:
            self.bind()
        server = self._uvicorn()
        assert self._socket is not None
        server.run(sockets=[self._socket])  # type: ignore[attr-defined]

    def start_in_thread(self) -> None:
        """Serve beside a run: a daemon thread, no signal handlers of its own."""
        if self._socket is None:
            self.bind()
        server = self._uvicorn()  # off the main thread uvicorn installs no signal handlers: the run keeps Ctrl-C
        self._server = server
        sockets = [self._socket]
        self._thread = threading.Thread(target=lambda: server.run(sockets=sockets), name="viewer", daemon=True)  # type: ignore[attr-defined]
        self._thread.start()

    def stop(self) -> None:
        if self._server is not None:
            self._server.should_exit = True  # type: ignore[attr-defined]
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._socket is not None:
            self._socket.close()
