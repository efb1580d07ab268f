"""Request-size limits as a plain ASGI middleware (no per-request overhead beyond a header check)."""

from __future__ import annotations

import json
from typing import Any, Awaitable, Callable

from fastapi import HTTPException

Scope = dict[str, Any]
Message = dict[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` when a streamed body passes its limit (the app's handler answers 413)."""

    def __init__(self, limit: int) -> None:
        super().__init__(status_code=413, detail=f"request body larger than {limit} bytes")


def _payload(limit: int) -> bytes:
    msg = f"request body larger than {limit} bytes"
    return json.dumps({"error": {"type": "PayloadTooLarge", "message": msg, "field": "body"}, "detail": msg}).encode()


class BodyLimitMiddleware:
    """413 when Content-Length (or the streamed body) passes the limit; uploads get a larger one."""

    def __init__(self, app: Any, default_limit: int, upload_limit: int, upload_suffix: str = "/surveys") -> None:
        self.app, self.default_limit, self.upload_limit, self.upload_suffix = app, default_limit, upload_limit, upload_suffix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        limit = self.upload_limit if scope["path"].rstrip("/").endswith(self.upload_suffix) else self.default_limit
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = -1
                if n < 0 or n > limit:
                    await self._reject(send, limit, 413 if n > limit else 400)
                    return
                break
        seen = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return msg

        async def tracking_send(msg: Message) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            if not started:
                await self._reject(send, limit, 413)

    @staticmethod
    async def _reject(send: Send, limit: int, status: int) -> None:
        body = _payload(limit) if status == 413 else json.dumps(
            {"error": {"type": "BadRequest", "message": "invalid Content-Length", "field": "content-length"},
             "detail": "invalid Content-Length"}).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})
