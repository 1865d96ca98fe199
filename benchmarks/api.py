"""The REST API under load: replacement latency with 64 concurrent clients, and bulk ingest.

    python -m benchmarks.api [--seconds 20] [--workers 2] [--record]

Runs its own embedded PostgreSQL (temporary directory) with 1,000 known
objects × 20 action-roles (5 % observed, the rest predicted, as after a
refit), serves the API with uvicorn (``--workers`` processes) and measures

* POST /v1/replacements with 50 candidates per request from 64 concurrent
  keep-alive connections (a closed loop: each sends its next request when the
  answer arrives), p50/p99 latency and throughput; the load generator is a
  minimal asyncio HTTP/1.1 client in its own process, sharing the 2 cores;
* POST /v1/observations with 100,000 rows in batches of 20,000, rows/s,
  against the baseline of importing the same rows from a CSV file with
  `roar import` (same staging, validation and upsert, no HTTP or JSON).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import psycopg

from benchmarks.common import record, stamp, table
from roar.api.serve import free_port
from roar.db import apikeys, embedded, migrate
from roar.db.connect import with_user
from roar.settings import Settings

OBJECTS = 1000
ACTION_ROLES = [
    ("cut", None), ("cut", "with"), ("cut", "on"), ("drop", None), ("drop", "from"), ("drop", "into"),
    ("pick place", None), ("pick place", "from"), ("pick place", "to"), ("pour", None), ("pour", "into"),
    ("pour", "from"), ("stir", None), ("stir", "with"), ("stir", "in"), ("place", "on"), ("place", "in"),
    ("put", "into"), ("roll", None), ("mix", "with"),
]  # fmt: skip
CONCURRENCY = 64
CANDIDATES = 50


def populate(url: str, rng: np.random.Generator) -> None:
    """1,000 objects × 20 action-roles: 5 % observations, every other cell a prediction of one model run."""
    truth = rng.random((OBJECTS, len(ACTION_ROLES))) < 0.4
    observed = rng.random(truth.shape) < 0.05
    with psycopg.connect(url) as conn:
        run = conn.execute(
            "INSERT INTO roar.model_run (table_name, learner, status) VALUES ('roar.action_object', "
            "'benchmark', 'finished') RETURNING id"
        ).fetchone()[0]
        with conn.cursor().copy(
            "COPY roar.action_object (action, role, object, relation, confidence, source, model_run) FROM STDIN"
        ) as copy:
            for i in range(OBJECTS):
                for j, (action, role) in enumerate(ACTION_ROLES):
                    if observed[i, j]:
                        copy.write_row((action, role, f"object-{i:04d}", bool(truth[i, j]), None, "observed", None))
                    else:
                        p = float(np.clip(rng.normal(0.8, 0.1), 0.5, 1.0))
                        copy.write_row((action, role, f"object-{i:04d}", bool(truth[i, j]), p, "predicted", run))
        conn.commit()
        conn.execute("ANALYZE roar.action_object")
        conn.commit()


def start_api(url: str, port: int, workers: int) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env.update(ROAR_DATABASE_URL=url, ROAR_API_POOL_SIZE="16")
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "roar.api:create_app", "--factory", "--port", str(port),
         "--workers", str(workers), "--log-level", "warning", "--no-access-log"],
        env=env,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=2).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("the API did not start")


def _bodies(seed: int, n: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        picks = rng.choice(OBJECTS, size=CANDIDATES + 1, replace=False)
        required = [ACTION_ROLES[k] for k in rng.choice(len(ACTION_ROLES), size=3, replace=False)]
        out.append(
            json.dumps(
                {
                    "missing": f"object-{picks[0]:04d}",
                    "required": [{"action": a, "role": r} for a, r in required],
                    "candidates": [f"object-{k:04d}" for k in picks[1:]],
                }
            ).encode()
        )
    return out


def _requests(baseline: bool) -> list[bytes]:
    """Whole HTTP requests: replacement queries, or the static OpenAPI document as the baseline."""
    if baseline:
        return [b"GET /openapi.json HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"]
    return [
        (
            f"POST /v1/replacements HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        ).encode()
        + body
        for body in _bodies(0, 512)
    ]


async def _client(
    port: int,
    requests: list[bytes],
    stop: float,
    latencies: list[float],
    errors: list[int],
    interval: float = 0.0,
    index: int = 0,
) -> None:
    """One keep-alive connection. interval 0: closed loop; else open loop, one request per interval.

    In the open loop latency counts from the scheduled send time, so a slow
    answer that delays the next request is charged to that request too (no
    coordinated omission).
    """
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    k = 0
    scheduled = time.perf_counter() + interval * np.random.default_rng(index).random()  # spread the clients out
    while time.perf_counter() < stop:
        request = requests[k % len(requests)]
        k += 1
        if interval:
            await asyncio.sleep(max(0.0, scheduled - time.perf_counter()))
            started = scheduled
            scheduled += interval
        else:
            started = time.perf_counter()
        writer.write(request)
        await writer.drain()
        status = await reader.readline()
        length = 0
        while (line := await reader.readline()) not in (b"\r\n", b""):
            if line.lower().startswith(b"content-length:"):
                length = int(line.split(b":")[1])
        await reader.readexactly(length)
        latencies.append(time.perf_counter() - started)
        if not status.startswith(b"HTTP/1.1 200"):
            errors.append(int(status.split()[1]))
    writer.close()


def _load(port: int, seconds: float, rate: float, baseline: bool, queue) -> None:
    async def run() -> tuple[list[float], list[int]]:
        latencies: list[float] = []
        errors: list[int] = []
        requests = _requests(baseline)
        warm = time.perf_counter() + 2.0
        await asyncio.gather(*(_client(port, requests, warm, [], []) for _ in range(CONCURRENCY)))
        stop = time.perf_counter() + seconds
        interval = CONCURRENCY / rate if rate else 0.0
        await asyncio.gather(
            *(_client(port, requests, stop, latencies, errors, interval, index) for index in range(CONCURRENCY))
        )
        return latencies, errors

    queue.put(asyncio.run(run()))


def replacement_latency(port: int, seconds: float, rate: float = 0.0, baseline: bool = False) -> dict:
    """Closed loop (rate 0: as fast as answers come) or open loop at ``rate`` requests/s in total.

    ``baseline``: the same load on GET /openapi.json (static, no database), which shows what the
    machine, uvicorn and the load generator cost by themselves.
    """
    queue: mp.Queue = mp.Queue()
    proc = mp.Process(target=_load, args=(port, seconds, rate, baseline, queue))
    proc.start()
    latencies, errors = queue.get()
    proc.join()
    lat = np.array(latencies)
    return {
        "requests": len(lat),
        "rate": len(lat) / seconds,
        "p50": float(np.percentile(lat, 50) * 1000),
        "p99": float(np.percentile(lat, 99) * 1000),
        "errors": len(errors),
    }


def ingest(port: int, key: str, url: str, tmp: Path) -> dict:
    rows = [
        {"kind": "action_object", "action": ACTION_ROLES[k % 20][0], "role": ACTION_ROLES[k % 20][1],
         "object": f"ingest-{k // 20:05d}", "relation": bool(k % 3), "confidence": 0.9}
        for k in range(100_000)
    ]  # fmt: skip
    started = time.perf_counter()
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers={"X-API-Key": key}, timeout=300) as http:
        for start in range(0, len(rows), 20_000):
            answer = http.post("/v1/observations", json={"observations": rows[start : start + 20_000]})
            answer.raise_for_status()
    api_seconds = time.perf_counter() - started
    # baseline: the same rows (other object names) through `roar import` of a CSV file
    csv = tmp / "ingest.csv"
    csv.write_text(
        "action,role,object,relation,confidence\n"
        + "".join(
            f"{r['action']},{r['role'] or ''},file-{r['object']},{str(r['relation']).lower()},0.9\n" for r in rows
        )
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env["ROAR_DATABASE_URL"] = url
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "roar.cli", "import", str(csv), "--into", "action_object"], env=env,
                   check=True, capture_output=True)  # fmt: skip
    file_seconds = time.perf_counter() - started
    return {"rows": len(rows), "api": len(rows) / api_seconds, "file": len(rows) / file_seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rate", type=float, default=0.0, help="open-loop rate (default: 1/4 and 1/2 of capacity)")
    parser.add_argument("--record", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), database_url=None, database_name="roar")
        url = embedded.start(settings)
        try:
            migrate.upgrade(url)
            populate(with_user(url, "roar_learner"), np.random.default_rng(0))
            with psycopg.connect(url) as conn:
                key = apikeys.create(conn, "benchmark")
            port = free_port()
            api = start_api(url, port, args.workers)
            try:
                closed = replacement_latency(port, args.seconds)
                rates = [args.rate] if args.rate else [round(closed["rate"] * f, -1) for f in (0.25, 0.5)]
                opened = [(rate, replacement_latency(port, args.seconds, rate)) for rate in rates]
                static = [(rate, replacement_latency(port, args.seconds, rate, baseline=True)) for rate in rates]
                loaded = ingest(port, key, url, Path(tmp))
            finally:
                api.terminate()
                api.wait()
        finally:
            embedded.stop(settings)
    latency_table = table(
        ["load (64 connections)", "requests", "throughput", "p50", "p99", "errors", "target p99 ≤ 20 ms"],
        [[load, r["requests"], f"{r['rate']:.0f}/s", f"{r['p50']:.1f} ms", f"{r['p99']:.1f} ms", r["errors"],
          "met" if r["p99"] <= 20 else "NOT met"]
         for load, r in [("closed loop (back to back)", closed),
                         *((f"open loop, {rate:.0f} requests/s offered", r) for rate, r in opened),
                         *((f"baseline: GET /openapi.json, open loop {rate:.0f}/s", r) for rate, r in static)]],
    )  # fmt: skip
    ingest_table = table(
        ["rows", "POST /v1/observations", "`roar import` (baseline)", "ratio", "target ≥ 50,000 rows/s"],
        [[loaded["rows"], f"{loaded['api']:,.0f} rows/s", f"{loaded['file']:,.0f} rows/s",
          f"{loaded['api'] / loaded['file']:.2f}", "met" if loaded["api"] >= 50_000 else "NOT met"]],
    )  # fmt: skip
    print(latency_table + "\n\n" + ingest_table)
    if args.record:
        command = f"python -m benchmarks.api --seconds {args.seconds:.0f} --workers {args.workers} --record"
        record(
            "api",
            f"## REST API (issue 7)\n\n{stamp(command)}\n\n"
            f"1,000 objects × 20 action-roles (5 % observed, the rest predicted); uvicorn with "
            f"{args.workers} worker processes; the load generator shares the same 2 cores.\n\n"
            f"### POST /v1/replacements, 50 candidates, 3 required affordances, 64 connections\n\n"
            f"{latency_table}\n\n"
            f"### Bulk ingest\n\n{ingest_table}",
        )


if __name__ == "__main__":
    main()
