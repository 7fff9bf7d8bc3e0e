"""Serving the viewer with uvicorn: in the foreground (`cell view`), or beside a run (`cell run
--view`) in a process of its own, so that none of its work holds the run's interpreter. The
socket is bound first, by the command the user started, so a port in use is one clear error
before anything runs, and the page can connect as soon as the URL is printed."""

from __future__ import annotations

import errno
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cell.viewer.app import ViewerState

logger = logging.getLogger(__name__)

LOCALHOST = "127.0.0.1"


class PortInUseError(OSError):
    pass


@dataclass
class ViewerServer:
    state: ViewerState
    host: str = LOCALHOST
    port: int = 8765
    allow_hosts: tuple[str, ...] = ()  # host names answered beside the served address's own ('*': any)
    _socket: socket.socket | None = field(default=None, repr=False)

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

        from cell.viewer.app import create_app
        from cell.viewer.hosts import served_names

        config = uvicorn.Config(create_app(self.state, served_names(self.host, self.allow_hosts)), log_level="warning", access_log=False, lifespan="off")
        return uvicorn.Server(config)

    def adopt(self, fd: int) -> None:
        """Serve on a listening socket a parent process bound and handed down."""
        self._socket = socket.socket(fileno=fd)
        self.port = self._socket.getsockname()[1]

    def serve_forever(self, parent_pid: int | None = None) -> None:
        """Until Ctrl-C or SIGTERM (uvicorn handles both and returns), or, with `parent_pid`, until
        that process is gone."""
        if self._socket is None:
            self.bind()
        server = self._uvicorn()
        if parent_pid is not None:
            threading.Thread(target=_exit_with_parent, args=(server, parent_pid), name="parent-watch", daemon=True).start()
        assert self._socket is not None
        server.run(sockets=[self._socket])  # type: ignore[attr-defined]

    def spawn(self, workspace: Path, component: str) -> subprocess.Popen[bytes]:
        """`cell view WORKSPACE --follow COMPONENT` in a child process, on this server's socket."""
        if self._socket is None:
            self.bind()
        assert self._socket is not None
        fd = self._socket.fileno()
        command = [sys.executable, "-c", "from cell.cli.main import main; main()", "view", str(workspace), "--follow", component,
                   "--follow-since", repr(self.state.live_since), "--socket-fd", str(fd), "--parent-pid", str(os.getpid()),
                   "--host", self.host, *(option for name in self.allow_hosts for option in ("--allow-host", name))]
        # its own session: a Ctrl-C at the terminal reaches the run, which then stops the viewer
        child = subprocess.Popen(command, pass_fds=(fd,), stdin=subprocess.DEVNULL, start_new_session=True)
        self._socket.close()
        self._socket = None
        return child


def stop_child(child: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            logger.warning("the viewer did not stop within %.0f s; killing it", timeout_s)
            child.kill()
            child.wait(timeout=timeout_s)


def _exit_with_parent(server: object, parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    server.should_exit = True  # type: ignore[attr-defined]
