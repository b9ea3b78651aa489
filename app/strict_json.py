"""Request bodies are strict JSON: ``NaN``, ``Infinity`` and ``-Infinity`` (which Python's parser accepts but JSON has
not), and numbers beyond a float's range, are answered 400 with where they are, before any route sees the body.

Without this a NaN reached pydantic, whose validation error echoed it back and could not be written as JSON (the
client got "Out of range float values are not JSON compliant", about the response, not its input), and a NaN in a
free-form field (``ppo`` overrides) would have passed validation.
"""

from __future__ import annotations

import json
import math
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

_NOT_JSON = object()  # stands for a NaN or an Infinity while the body is parsed


def non_finite_path(body: bytes) -> tuple[str, str] | None:
    """(what is wrong, where: ``at units.0.x``) of the first NaN/Infinity in a JSON ``body``, or of a number too
    large for a float (``1e999``, which Python reads as infinity); None when there is none or the body is no JSON at
    all (the route then reports that as usual)."""
    found: list[str] = []

    def constant(name: str) -> object:
        found.append(f"{name} is not valid JSON")
        return _NOT_JSON

    def number(literal: str) -> object:
        value = float(literal)
        if math.isfinite(value):
            return value
        found.append(f"{literal[:40]} is out of a number's range")
        return _NOT_JSON

    try:
        document = json.loads(body, parse_constant=constant, parse_float=number)
    except (ValueError, RecursionError):  # JSONDecodeError and bad UTF-8 are both ValueErrors
        return None
    if not found:
        return None
    try:
        path = _path_to(document, _NOT_JSON)
    except RecursionError:
        path = ["(deep inside)"]
    return found[0], f"at {'.'.join(path)}" if path else "at the top level"


def _path_to(value: Any, target: object) -> list[str] | None:
    if value is target:
        return []
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        path = _path_to(item, target)
        if path is not None:
            return [str(key), *path]
    return None


def _is_json(scope: Scope) -> bool:
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            media = value.split(b";")[0].strip().lower()
            return media == b"application/json" or (media.startswith(b"application/") and media.endswith(b"+json"))
    return False


class StrictJSONMiddleware:
    """ASGI middleware: a JSON request body holding NaN/Infinity gets 400 ``{"detail": "request body: NaN is not valid
    JSON (at units.0.x); ..."}``; every other request passes through unchanged (its body replayed to the app)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not _is_json(scope):
            await self.app(scope, receive, send)
            return
        # FastAPI reads a JSON body whole before parsing it, so buffering it here holds nothing more than it would
        messages: list[Message] = []
        body = bytearray()
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                break
            body += message.get("body", b"")
            if not message.get("more_body", False):
                break
        problem = non_finite_path(bytes(body))
        if problem is not None:
            what, where = problem
            await _send_json(send, 400, {"detail": f"request body: {what} ({where}); "
                                                   "send a finite number, or null where the field allows it"})
            return

        async def replay() -> Message:
            return messages.pop(0) if messages else await receive()

        await self.app(scope, replay, send)


async def _send_json(send: Send, status: int, content: dict[str, Any]) -> None:
    payload = json.dumps(content).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]})
    await send({"type": "http.response.body", "body": payload})
