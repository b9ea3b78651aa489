"""Play it yourself over a WebSocket (``/api/play``): a person plays one chef, an agent the other (app.play).

Client -> server, JSON objects:
    ``{"type": "start", "agent", "partner"?, "layout"?, "units"?, "human_index"?, "steps"?, "tick_hz"?, "queue"?,
    "seed"?}`` starts a game (one at a time per connection); ``{"type": "action", "action": "up|down|left|right|
    stay|interact"}`` queues a key press; ``{"type": "stop"}`` abandons the game (nothing is stored).
Server -> client:
    ``{"type": "frame", ...}`` the start frame and one per tick (``core.sim.render.frame_json`` with
    ``score_so_far``, ``step``, ``steps``, ``human_action``, ``queued``, ``dropped``, ``agent_ms``);
    ``{"type": "done", "trajectory_id", "score", "comparison", ...}`` when the game is over and stored;
    ``{"type": "stopped", "step"}`` after a stop; ``{"type": "error", "detail"}`` for anything refused.
A disconnect mid-game stores nothing.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.concurrency import run_in_threadpool

from app.play import PlayManager, PlaySession, play_manager
from app.service import NotFound
from core.errors import Refused

LOG = logging.getLogger("batlab.api.play")
MAX_MESSAGE_CHARS = 64 * 1024

router = APIRouter(tags=["play"])


class Connection:
    """One WebSocket: at most one game at a time, its tick loop a task beside the loop that reads messages."""

    def __init__(self, websocket: WebSocket, manager: PlayManager) -> None:
        self.websocket, self.manager = websocket, manager
        self.session: PlaySession | None = None
        self.runner: asyncio.Task | None = None
        self._send_lock = asyncio.Lock()

    async def send(self, message: dict[str, Any]) -> None:
        async with self._send_lock:
            await self.websocket.send_json(message)

    async def serve(self) -> None:
        """Read messages until the client goes; each refused one is answered with an error, the game runs on."""
        while True:
            text = await self.websocket.receive_text()
            try:
                await self.handle(self._parse(text))
            except (Refused, NotFound, PermissionError) as error:  # PermissionError: not the workspace's key
                await self.send({"type": "error", "detail": str(error)})

    @staticmethod
    def _parse(text: str) -> dict[str, Any]:
        if len(text) > MAX_MESSAGE_CHARS:
            raise Refused(f"a message is at most {MAX_MESSAGE_CHARS} characters")
        try:
            message = json.loads(text, parse_constant=_refuse_constant)
        except json.JSONDecodeError as error:
            raise Refused(f"messages are JSON objects; this one is not JSON: {error}") from None
        if not isinstance(message, dict):
            raise Refused(f"messages are JSON objects with a type, got {type(message).__name__}")
        return message

    async def handle(self, message: dict[str, Any]) -> None:
        kind = message.get("type")
        if kind == "start":
            await self.start(message)
        elif kind == "action":
            self.playing().press(message.get("action"))
        elif kind == "stop":
            await self.stop()
        else:
            raise Refused(f"unknown message type {kind!r}; send start, action or stop")

    def playing(self) -> PlaySession:
        if self.session is None:
            raise Refused("no game is being played: send start first")
        return self.session

    async def start(self, message: dict[str, Any]) -> None:
        if self.session is not None:
            raise Refused("a game is being played on this connection: send stop first, or wait for done")
        session = await run_in_threadpool(self.manager.start, message)
        self.session = session
        self.runner = asyncio.create_task(self._play(session))

    async def _play(self, session: PlaySession) -> None:
        """Tick the game, then store and compare it and say done. Cancelled (stop, disconnect): nothing stored."""
        try:
            await session.run(self.send, executor=self.manager.executor)
            result = await run_in_threadpool(self.manager.finish, session)
            await self.send(result)
        except (Refused, NotFound) as error:
            await self.send({"type": "error", "detail": str(error)})
        except (WebSocketDisconnect, RuntimeError) as error:  # the client went while a frame was sent
            LOG.info("play session %d ended: %s", session.id, error)
        except Exception:  # a bug: logged, and the client told rather than left waiting
            LOG.exception("play session %d failed", session.id)
            await self.send({"type": "error", "detail": "internal error; it is logged"})
        finally:
            self.manager.release(session)
            if self.session is session:
                self.session = None

    async def stop(self) -> None:
        session = self.playing()
        if session.game.done:
            raise Refused("the game is over: its result is being stored and compared")
        step = session.game.t
        await self.close()
        await self.send({"type": "stopped", "step": step})

    async def close(self) -> None:
        """Cancel a running game (its rows were never written) and wait for its task to end."""
        runner, self.runner = self.runner, None
        if runner is not None and not runner.done():
            if self.session is not None and self.session.game.done:
                await asyncio.shield(runner)  # finished: let it be stored, whole
                return
            runner.cancel()
            try:
                await runner
            except asyncio.CancelledError:
                pass


def _refuse_constant(name: str) -> Any:
    raise Refused(f"{name} is not a number JSON allows: send finite numbers")


@router.websocket("/play")
async def play(websocket: WebSocket) -> None:
    """Play one chef beside an agent; see the module docstring for the messages."""
    manager = play_manager(websocket.app.state.service)
    await websocket.accept()
    connection = Connection(websocket, manager)
    try:
        await connection.serve()
    except WebSocketDisconnect:
        pass
    finally:
        await connection.close()
