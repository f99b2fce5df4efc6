"""The baseline of the service benchmarks: a bare FastAPI endpoint that returns a constant.

``uvicorn benchmarks.service_bare:app``: one ``async def`` route, no middleware, no body
parsing, and a response the size of a one-step answer; what any FastAPI service pays per
request on this machine, before doing anything.

``POST /v1/steps`` is the floor of a vector step: it reads the body and parses it (orjson,
what the service's fast path parses with), and answers a constant of the size and shape a
nav2d-size model's answer has for that many items (per item a session id, a reward, hidden
and cell rows of 2 float32 values each, its LSTM's size, and the next ``t``), made once per
item count.
"""

from __future__ import annotations

import numpy as np
import orjson
from fastapi import FastAPI, Request
from starlette.responses import Response

__all__ = ["app"]

_ANSWER = b'{"rewards":[0.12345678],"hidden":[[0.1234567,-0.7654321]],"t":1}'

#: Hidden size of the benchmark's model (nav2d-size CSC).
_HIDDEN = 2
_VECTOR: dict[int, bytes] = {}

app = FastAPI()


def _vector_answer(n: int) -> bytes:
    """A constant answer for n items, shaped as the service's (values drawn once)."""
    answer = _VECTOR.get(n)
    if answer is None:
        rng = np.random.default_rng(n)
        rows = rng.normal(size=(n, 2 * _HIDDEN + 1)).astype(np.float32)
        items = [
            {
                "session_id": f"{k:032x}",
                "reward": row[0],
                "hidden": row[1 : 1 + _HIDDEN],
                "cell": row[1 + _HIDDEN :],
                "t": 1,
            }
            for k, row in enumerate(rows)
        ]
        body = {"items": items, "errors": 0}
        answer = _VECTOR[n] = orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY)
    return answer


@app.post("/bare/{sid}")
async def bare(sid: str) -> Response:
    return Response(_ANSWER, media_type="application/json")


@app.post("/v1/steps")
async def bare_steps(request: Request) -> Response:
    items = orjson.loads(await request.body())["items"]
    return Response(_vector_answer(len(items)), media_type="application/json")


@app.get("/healthz")
async def healthz() -> Response:
    return Response(b'{"status":"ok"}', media_type="application/json")
