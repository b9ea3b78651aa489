"""Who may do what: the bearer token required off loopback, the read-only demo mode, and the request-body cap.

Off loopback the dashboard faces a network. ``Settings.access()`` decides, once at start: on a loopback address
everything is open (one person on one machine, as before); elsewhere either a token (``BATLAB_TOKEN``, or one
generated at start and printed once as ``token: <value>``) is required on every ``/api`` call as
``Authorization: Bearer <token>`` and on the viser connection (``?token=`` in its URL), or ``read_only`` is set
explicitly, and then requests without the token may only read and explore (``READ_ONLY_ALLOWED``): never start a
job, upload, save or delete. A request with the token is always the presenter's and may do everything.

``AccessMiddleware`` (pure ASGI, before any route) answers 401 (no or wrong token), 403 (read-only) or 413 (a body
over ``max_request_bytes``, counted as it streams, whatever its Content-Length says) and changes nothing; tokens are
compared in constant time (``hmac.compare_digest``).
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import re
import secrets
from dataclasses import dataclass
from urllib.parse import parse_qs

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.queue import VIEWER

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
READ_ONLY_ALLOWED: tuple[tuple[str, str], ...] = (
    ("POST", r"/api/layouts/validate"),
    ("POST", r"/api/evaluations"),
    ("POST", r"/api/workspaces"),
    ("PUT", r"/api/workspaces/[^/]+"),
    ("POST", r"/api/workspaces/[^/]+/(undo|games|attack|heat-value|compare|strongest|budget-curve|card)"),
    ("POST", r"/api/workspaces/[^/]+/scenario/[^/]+"),
)
"""The mutating routes a viewer without the token may call in read-only mode: checking a kitchen drawing, bounded
evaluations, and everything in the viewer's own workspace (held in memory, never stored) but saving it. Every other
POST/PUT/PATCH/DELETE is refused 403 (tests/test_access.py lists them from the OpenAPI schema)."""
_ALLOWED = tuple((method, re.compile(path + r"/?")) for method, path in READ_ONLY_ALLOWED)


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Access:
    """What the server enforces: a token (None: no token) and whether callers without it are read-only."""

    token: str | None
    read_only: bool
    generated: bool = False
    """The token was made at start (and is printed once), not given."""

    def allows_token(self, presented: str | None) -> bool:
        """Constant-time comparison of a presented token with the server's."""
        return self.token is not None and presented is not None and hmac.compare_digest(
            presented.encode(), self.token.encode())

    def describe(self) -> str:
        if self.token is None and not self.read_only:
            return "access: open (loopback only)"
        if self.read_only:
            return "access: read-only demo mode" + (" (the token gives the presenter full access)" if self.token
                                                    else "")
        return "access: a bearer token is required on every API call and on the scene"


def decide_access(host: str, *, token: str | None, read_only: bool) -> Access:
    """The access of a server bound to ``host`` (``Settings.access``'s rule, module docstring)."""
    if token is not None and len(token) < 16:
        raise ValueError("the token must be at least 16 characters")
    if is_loopback(host) and token is None:
        return Access(None, read_only)
    if token is None and not read_only:
        return Access(secrets.token_urlsafe(24), False, generated=True)
    return Access(token, read_only)


def bearer(headers: list[tuple[bytes, bytes]]) -> str | None:
    for name, value in headers:
        if name == b"authorization":
            scheme, _, credential = value.decode("latin-1").partition(" ")
            return credential.strip() if scheme.lower() == "bearer" else None
    return None


def read_only_allows(method: str, path: str) -> bool:
    return method not in MUTATING or any(m == method and p.fullmatch(path) for m, p in _ALLOWED)


class AccessMiddleware:
    """The token, the read-only mode and the body cap (module docstring), before any route."""

    def __init__(self, app: ASGIApp, *, access: Access, max_request_bytes: int) -> None:
        self.app, self.access, self.max_request_bytes = app, access, max_request_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket" and scope["path"].startswith("/api") and self.access.token is not None \
                and not self.access.read_only:  # /api/play: the token in the header or as ?token=
            query = scope.get("query_string", b"").decode("latin-1")
            if not self.access.allows_token(bearer(scope["headers"]) or scene_token("?" + query)):
                await receive()  # the connect message, then refuse before accepting
                await send({"type": "websocket.close", "code": 4401, "reason": "this server requires its token"})
                return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        client = scope.get("client")
        VIEWER.set(client[0] if client else "unknown")  # who queues (app.queue); copied into the route's thread
        path, method = scope["path"], scope["method"]
        if path.startswith("/api"):  # the token in the header, or (a download link) in the query
            query = scope.get("query_string", b"").decode("latin-1")
            presenter = self.access.allows_token(bearer(scope["headers"]) or scene_token("?" + query))
            if self.access.token is not None and not presenter and not self.access.read_only:
                await _answer(send, 401, "this server requires its token: open the page as /?token=TOKEN, or send "
                                         "the header 'Authorization: Bearer TOKEN' (the server printed it as "
                                         "'token: ...' when it started)", {"www-authenticate": "Bearer"})
                return
            if self.access.read_only and not presenter and not read_only_allows(method, path):
                await _answer(send, 403, f"read-only demo mode: {method} {path} would start work or change what is "
                                         "stored; only the presenter (with the token) may")
                return
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_request_bytes:
            await _answer(send, 413, f"the request body is {int(length):,} bytes; at most "
                                     f"{self.max_request_bytes:,} are accepted")
            return
        started = False

        async def tracked(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, _capped(receive, self.max_request_bytes), tracked)
        except BodyTooLarge as error:
            if started:
                raise
            await _answer(send, 413, str(error))


class BodyTooLarge(Exception):
    """A streamed body passed the cap (answered 413 by the app's handler)."""


def _capped(receive: Receive, limit: int) -> Receive:
    seen = 0

    async def wrapped() -> Message:
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > limit:
                raise BodyTooLarge(f"the request body passed {limit:,} bytes; at most {limit:,} are accepted")
        return message

    return wrapped


async def _answer(send: Send, status: int, detail: str, headers: dict[str, str] | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    raw += [(k.encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


def scene_token(path: str) -> str | None:
    """The ``token`` query parameter of a path (a viser WebSocket's, or a download link's), decoded."""
    values = parse_qs(path.partition("?")[2], keep_blank_values=True).get("token")
    return values[0] if values else None
