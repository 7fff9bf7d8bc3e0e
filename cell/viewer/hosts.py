"""Which Host headers the viewer answers: the names of the address it serves, and those the user
named. A page on another site that resolves its own name to this address (DNS rebinding) sends
that name, and gets 403: the viewer is read only by its user's browser."""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Iterable

from starlette.datastructures import Headers
from starlette.responses import PlainTextResponse
from starlette.types import ASGIApp, Receive, Scope, Send

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
ANY_HOST = "*"


def host_name(header: str) -> str:
    """The name in a Host header, without its port: 'Example:80' -> 'example', '[::1]:8765' -> '::1'."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[1 : header.find("]")] if "]" in header else header
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header


def _is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return address == "localhost"


def _is_any(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_unspecified
    except ValueError:
        return False


def served_names(bind_host: str, allowed: Iterable[str] = ()) -> frozenset[str]:
    """The host names a viewer bound to `bind_host` answers, with the user's `allowed` ones ('*': any)."""
    names = {bind_host.lower(), *(host_name(name) if name != ANY_HOST else ANY_HOST for name in allowed)}
    if _is_loopback(bind_host) or _is_any(bind_host):
        names |= LOOPBACK_NAMES
    if _is_any(bind_host):
        hostname = socket.gethostname().lower()
        names |= {hostname, socket.getfqdn(hostname).lower()}
    return frozenset(names)


class ServedHostsOnly:
    """ASGI middleware: 403 for a request whose Host header names none of `names`."""

    def __init__(self, app: ASGIApp, names: frozenset[str]) -> None:
        self.app = app
        self.names = names

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket") and ANY_HOST not in self.names:
            name = host_name(Headers(scope=scope).get("host", ""))
            if name not in self.names:
                message = (f"host {name or '(none)'!r} is not one this viewer serves ({', '.join(sorted(self.names))}); "
                           f"start it with --allow-host {name or 'NAME'} to answer it")
                await PlainTextResponse(message, status_code=403)(scope, receive, send)
                return
        await self.app(scope, receive, send)
