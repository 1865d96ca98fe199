"""The REST API under load: replacement latency with 64 concurrent clients, and bulk ingest.

    python -m benchmarks.api [--seconds 20] [--workers 2] [--record]

Runs its own embedded PostgreSQL (temporary directory) with 1,000 known
objects × 20 action-roles (5 % observed, the rest predicted, as after a
refit), serves the API with uvicorn (``--workers`` processes) and measures

* the machine itself: a busy loop that records every gap of more than 2 ms
  in its own progress (time the VM did not run it) -- the floor under any
  tail latency measured here;
* POST /v1/replacements with 50 candidates per request from 64 concurrent
  keep-alive connections, closed loop (each sends its next request when the
  answer arrives), with wrk (``apt-get install wrk``; the issue's load
  generator) and, for comparison with earlier runs, a minimal asyncio client;
  the baselines are GET /openapi.json (static, no database) and, as the
  floor, a minimal ASGI app (``benchmarks/minimal_asgi.py``: no FastAPI, no
  ROAR) under the same load, and with a single connection;
* POST /v1/observations with 100,000 rows in batches of 20,000, from one
  client and from two at once, rows/s, against the baseline of importing the
  same rows from a CSV file with `roar import` (same staging, validation and
  merge, no HTTP or JSON).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import psycopg

from benchmarks.common import REPO, record, stamp, table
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


@contextmanager
def populated_server() -> Iterator[tuple[str, Path]]:
    r"""A fresh embedded PostgreSQL in a temporary folder, migrated and :func:`populate`\ d: (owner URL, folder)."""
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), database_url=None, database_name="roar")
        url = embedded.start(settings)
        try:
            migrate.upgrade(url)
            populate(url, np.random.default_rng(0))  # as the owner: observations and one run's predictions
            yield url, Path(tmp)
        finally:
            embedded.stop(settings)


def _environment(url: str, **settings: str) -> dict[str, str]:
    """This process's environment with every ROAR_* replaced: the benchmark's database, and ``settings``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    return {**env, "ROAR_DATABASE_URL": url, **settings}


def start_api(url: str, port: int, workers: int, app: str = "roar.api.app:serving_app") -> subprocess.Popen:
    """``app`` (the ROAR API, or the minimal ASGI floor) served as `roar api` serves it, once it answers."""
    env = _environment(url, ROAR_API_POOL_SIZE="16")
    factory = app.startswith("roar.api")
    run = (f"from roar.api.workers import serve; serve('127.0.0.1', {port}, {workers}, app={app!r}, "
           f"factory={factory}, log_level='warning', access_log=False)")  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", run], env=env, cwd=REPO)
    probe = "/v1/health" if factory else "/"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}{probe}", timeout=2).status_code == 200:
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


def machine_stalls(seconds: float = 10.0) -> dict:
    """Run a busy loop and collect every gap of more than 2 ms in its progress: time the machine stole."""
    gaps: list[float] = []
    end = time.perf_counter() + seconds
    last = time.perf_counter()
    while (now := time.perf_counter()) < end:
        if now - last > 0.002:
            gaps.append(now - last)
        last = now
    return {"lost": sum(gaps) / seconds, "per_second": len(gaps) / seconds, "worst": max(gaps, default=0.0) * 1000,
            "over_20ms": sum(g > 0.020 for g in gaps) / seconds}  # fmt: skip


# wrk's Lua hooks: rotate through the request bodies; print the figures in one parseable line
WRK_REQUESTS = """
bodies = {BODIES}
counter = 0
request = function()
  counter = counter + 1
  local body = bodies[(counter % #bodies) + 1]
  return wrk.format("POST", "/v1/replacements", {["Content-Type"] = "application/json"}, body)
end
"""
WRK_REPORT = """
done = function(summary, latency, requests)
  local e = summary.errors
  local errors = e.status + e.connect + e.read + e.write + e.timeout
  local p50, p99 = latency:percentile(50), latency:percentile(99)
  io.write(string.format("ROAR %d %d %f %f\\n", summary.requests, errors, p50, p99))
end
"""


def wrk_latency(port: int, seconds: float, tmp: Path, get: str | None = None, connections: int = CONCURRENCY) -> dict:
    """wrk, one thread, closed loop: replacement queries, or plain GETs of ``get`` (the baselines)."""
    script = tmp / ("get.lua" if get else "replacements.lua")
    bodies = ",".join("[==[" + body.decode() + "]==]" for body in _bodies(0, 512))
    script.write_text(WRK_REPORT if get else WRK_REQUESTS.replace("{BODIES}", "{" + bodies + "}") + WRK_REPORT)
    url = f"http://127.0.0.1:{port}" + (get or "/v1/replacements")
    wrk = shutil.which("wrk") or "wrk"
    load = [wrk, "-t1", f"-c{connections}", "-s", str(script), url]
    subprocess.run([*load, "-d2s"], check=True, capture_output=True)  # warm-up
    out = subprocess.run([*load, f"-d{seconds:.0f}s"], check=True, capture_output=True, text=True).stdout
    line = next(row for row in out.splitlines() if row.startswith("ROAR "))
    requests, errors, p50, p99 = line.split()[1:]
    return {"requests": int(requests), "rate": int(requests) / seconds, "p50": float(p50) / 1000,
            "p99": float(p99) / 1000, "errors": int(errors)}  # fmt: skip


def _requests() -> list[bytes]:
    """Whole HTTP requests (replacement queries) for the asyncio client."""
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


def _load(port: int, seconds: float, rate: float, requests: list[bytes], connections: int, queue) -> None:
    async def run() -> tuple[list[float], list[int]]:
        latencies: list[float] = []
        errors: list[int] = []
        warm = time.perf_counter() + 2.0
        await asyncio.gather(*(_client(port, requests, warm, [], []) for _ in range(connections)))
        stop = time.perf_counter() + seconds
        interval = connections / rate if rate else 0.0
        await asyncio.gather(
            *(_client(port, requests, stop, latencies, errors, interval, index) for index in range(connections))
        )
        return latencies, errors

    queue.put(asyncio.run(run()))


def replacement_latency(
    port: int, seconds: float, rate: float = 0.0, requests: list[bytes] | None = None, connections: int = CONCURRENCY
) -> dict:
    """The asyncio client: closed loop (rate 0: as fast as answers come) or open loop at ``rate`` requests/s.

    ``requests`` defaults to the replacement queries; ``connections`` to the issue's 64.
    """
    queue: mp.Queue = mp.Queue()
    proc = mp.Process(target=_load, args=(port, seconds, rate, requests or _requests(), connections, queue))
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


def _observation_bodies(prefix: str, rows: int, batch: int = 20_000) -> list[bytes]:
    """Request bodies of ``batch`` observations each, on objects named after ``prefix`` (encoded before timing)."""
    records = [
        {"kind": "action_object", "action": ACTION_ROLES[k % 20][0], "role": ACTION_ROLES[k % 20][1],
         "object": f"{prefix}-{k // 20:05d}", "relation": bool(k % 3), "confidence": 0.9}
        for k in range(rows)
    ]  # fmt: skip
    return [json.dumps({"observations": records[i : i + batch]}).encode() for i in range(0, rows, batch)]


def _post(port: int, key: str, bodies: list[bytes]) -> None:
    headers = {"X-API-Key": key, "Content-Type": "application/json"}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=300) as http:
        for body in bodies:
            http.post("/v1/observations", content=body).raise_for_status()


def ingest(port: int, key: str, url: str, tmp: Path, rows: int = 100_000) -> dict:
    """rows/s through POST /v1/observations from one client, from two at once, and through `roar import`."""
    one = _observation_bodies("one", rows)
    started = time.perf_counter()
    _post(port, key, one)
    one_client = rows / (time.perf_counter() - started)
    halves = [_observation_bodies(f"two{i}", rows // 2) for i in range(2)]
    started = time.perf_counter()
    with ThreadPoolExecutor(2) as clients:
        list(clients.map(lambda bodies: _post(port, key, bodies), halves))
    two_clients = rows / (time.perf_counter() - started)
    csv = tmp / "ingest.csv"
    csv.write_text(
        "action,role,object,relation,confidence\n"
        + "".join(f"{ACTION_ROLES[k % 20][0]},{ACTION_ROLES[k % 20][1] or ''},file-{k // 20:05d},"
                  f"{str(bool(k % 3)).lower()},0.9\n" for k in range(rows))
    )  # fmt: skip
    env = _environment(url)
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "roar.cli", "import", str(csv), "--into", "action_object"], env=env,
                   check=True, capture_output=True)  # fmt: skip
    file_rate = rows / (time.perf_counter() - started)
    return {"rows": rows, "one": one_client, "two": two_clients, "file": file_rate, "database": merge_rate(url, rows)}


def merge_rate(url: str, rows: int) -> float:
    """rows/s of the database's own write path: roar.merge_action_object on rows staged in SQL (no Python, no HTTP).

    The same cells as above on new objects, in batches of 20,000: what PostgreSQL itself sustains for this table
    with its indexes, foreign keys and outbox, i.e. the ceiling of every client-side path.
    """
    actions = "ARRAY[" + ", ".join(f"'{a}'" for a, _ in ACTION_ROLES) + "]"
    roles = "ARRAY[" + ", ".join(f"'{r}'" if r else "NULL" for _, r in ACTION_ROLES) + "]::text[]"
    elapsed = 0.0
    with psycopg.connect(with_user(url, "roar_client")) as conn:
        for start in range(0, rows, 20_000):
            conn.execute(
                "CREATE TEMP TABLE batch ON COMMIT DROP AS SELECT k, "
                f"({actions})[k %% 20 + 1] AS action, ({roles})[k %% 20 + 1] AS role, "
                "'db-' || lpad((k / 20)::text, 5, '0') AS object, k %% 3 <> 0 AS relation, 0.9::real AS confidence "
                "FROM generate_series(%s::int, %s::int) AS k",
                (start, start + 19_999),
            )
            began = time.perf_counter()
            conn.execute(
                "SELECT roar.merge_action_object(array_agg(action ORDER BY k), array_agg(role ORDER BY k), "
                "array_agg(object ORDER BY k), array_agg(relation ORDER BY k), array_agg(confidence ORDER BY k), "
                "array_fill('observed'::text, ARRAY[count(*)::int])) FROM batch"
            )
            conn.commit()
            elapsed += time.perf_counter() - began
    return rows / elapsed


TARGET_P99_MS = 10.0  # issue 26 (issue 7 asked 20 ms): replacements at 64 connections with 2 workers


def _latency_row(label: str, r: dict, floor: dict) -> list[object]:
    """A latency run's row; the target applies to the replacement runs only (the others are baselines)."""
    target = ("met" if r["p99"] <= TARGET_P99_MS else "NOT met") if "replacements" in label else "-"
    return [label, r["requests"], f"{r['rate']:.0f}/s", f"{r['p50']:.1f} ms", f"{r['p99']:.1f} ms",
            f"{r['p99'] / floor['p99']:.2f}", r["errors"], target]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each latency run")
    parser.add_argument("--workers", type=int, default=2, help="uvicorn worker processes")
    parser.add_argument("--record", action="store_true", help="write the tables into docs/benchmarks.md")
    args = parser.parse_args()
    if shutil.which("wrk") is None:
        sys.exit("wrk is not installed (apt-get install wrk); it is the load generator of this benchmark")
    stalls = machine_stalls()
    with populated_server() as (url, tmp):
        with psycopg.connect(url) as conn:
            key = apikeys.create(conn, "benchmark")
        port = free_port()
        api = start_api(url, port, args.workers)
        try:
            runs = [
                ("POST /v1/replacements, wrk, closed loop", wrk_latency(port, args.seconds, tmp)),
                ("POST /v1/replacements, asyncio client, closed loop", replacement_latency(port, args.seconds)),
            ]
            quarter = round(runs[0][1]["rate"] / 4, -1)  # well below capacity: latency without queueing
            runs.append((f"POST /v1/replacements, asyncio client, open loop {quarter:.0f}/s",
                         replacement_latency(port, args.seconds, quarter)))  # fmt: skip
            runs.append(("baseline: GET /v1/health (ROAR's route, no query), wrk, closed loop",
                         wrk_latency(port, args.seconds, tmp, get="/v1/health")))  # fmt: skip
            runs.append(("baseline: GET /openapi.json (static, FastAPI), wrk, closed loop",
                         wrk_latency(port, args.seconds, tmp, get="/openapi.json")))  # fmt: skip
            loaded = ingest(port, key, url, tmp)
        finally:
            api.terminate()
            api.wait()
        floor = start_api(url, port, args.workers, app="benchmarks.minimal_asgi:app")
        try:
            for connections in (CONCURRENCY, 1):
                label = f"floor: minimal ASGI app (no FastAPI, no ROAR), wrk, {connections} connection(s)"
                runs.append((label, wrk_latency(port, args.seconds, tmp, get="/", connections=connections)))
        finally:
            floor.terminate()
            floor.wait()
    stall_table = table(
        ["time lost to stalls > 2 ms", "stalls per second", "of them > 20 ms, per second", "worst stall"],
        [[f"{stalls['lost']:.1%}", f"{stalls['per_second']:.1f}", f"{stalls['over_20ms']:.1f}",
          f"{stalls['worst']:.0f} ms"]],
    )  # fmt: skip
    floor = next(r for label, r in runs if label.startswith("floor") and f" {CONCURRENCY} connection" in label)
    latency_table = table(
        ["load (64 connections unless said)", "requests", "throughput", "p50", "p99",
         f"p99 / the minimal app's at {CONCURRENCY}", "errors", f"target p99 ≤ {TARGET_P99_MS:.0f} ms"],
        [_latency_row(label, r, floor) for label, r in runs],
    )  # fmt: skip
    ingest_table = table(
        ["path (100,000 rows)", "rows/s", "ratio to `roar import` (baseline)", "target ≥ 50,000 rows/s"],
        [[label, f"{loaded[k]:,.0f}", f"{loaded[k] / loaded['file']:.2f}", "met" if loaded[k] >= 50_000 else "NOT met"]
         for label, k in (("POST /v1/observations, 1 client", "one"), ("POST /v1/observations, 2 clients", "two"),
                          ("`roar import` of a CSV file (baseline)", "file"),
                          ("the database alone: roar.merge_action_object on rows staged in SQL", "database"))],
    )  # fmt: skip
    print(stall_table + "\n\n" + latency_table + "\n\n" + ingest_table)
    if args.record:
        command = f"python -m benchmarks.api --seconds {args.seconds:.0f} --workers {args.workers} --record"
        record(
            "api",
            f"## REST API (issue 7)\n\n{stamp(command)}\n\n"
            f"1,000 objects × 20 action-roles (5 % observed, the rest predicted); uvicorn with "
            f"{args.workers} worker processes; the load generator shares the same 2 cores.\n\n"
            f"### The machine: a busy loop, alone, for 10 s\n\n{stall_table}\n\n"
            f"### POST /v1/replacements, 50 candidates, 3 required affordances, 64 connections (issues 7, 26)\n\n"
            f"{latency_table}\n\n"
            f"### Bulk ingest, batches of 20,000 rows\n\n{ingest_table}",
        )


if __name__ == "__main__":
    main()
