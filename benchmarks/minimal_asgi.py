"""The smallest HTTP application uvicorn can serve: the floor under any latency measured on this machine.

``benchmarks.api`` puts it under the same wrk load as the REST API. Its
answer is a fixed JSON body of about the size of a replacement answer; it
touches no database and no ROAR code, so whatever tail latency it shows
belongs to the machine, the kernel's loopback and uvicorn.
"""

from __future__ import annotations

BODY = b'{"replacements": []' + b" " * 1000 + b"}"
HEADERS = [(b"content-type", b"application/json"), (b"content-length", str(len(BODY)).encode())]


async def app(scope, receive, send) -> None:
    if scope["type"] != "http":
        return
    while (await receive()).get("more_body"):
        pass
    await send({"type": "http.response.start", "status": 200, "headers": HEADERS})
    await send({"type": "http.response.body", "body": BODY})
