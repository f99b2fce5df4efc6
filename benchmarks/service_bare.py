"""The baseline of the service benchmarks: a bare FastAPI endpoint that returns a constant.

``uvicorn benchmarks.service_bare:app``: one ``async def`` route, no middleware, no body
parsing, and a response the size of a one-step answer; what any FastAPI service pays per
request on this machine, before doing anything.
"""

from __future__ import annotations

from fastapi import FastAPI
from starlette.responses import Response

__all__ = ["app"]

_ANSWER = b'{"rewards":[0.12345678],"hidden":[[0.1234567,-0.7654321]],"t":1}'

app = FastAPI()


@app.post("/bare/{sid}")
async def bare(sid: str) -> Response:
    return Response(_ANSWER, media_type="application/json")


@app.get("/healthz")
async def healthz() -> Response:
    return Response(b'{"status":"ok"}', media_type="application/json")
