"""Read replicas (issue 16, part 3): API reads with one local standby against the primary alone, replica lag under
writes, and stale reads after the caller's own write.

    python -m benchmarks.replicas [--seconds 10] [--workers 2] [--connections 64] [--record]

On the populated database of ``benchmarks.api`` (1,000 objects × 20
action-roles) with one local hot standby (`roar db replica start`, no delay):

* **read throughput**: the same closed-loop read load (the asyncio client of
  ``benchmarks.api``; GET /v1/affordances?object= and GET /v1/objects/{name}
  of random objects) against `roar api` with the primary alone, then with
  ``ROAR_READ_URLS`` naming the standby; the ratio is the second over the
  first. On one machine the standby does not add hardware: it competes with
  the primary, the API and the load generator for the same cores.
* **replica lag under a write load**: while a writer posts batches of 200
  observations through the API without pause, a probe reads the primary's
  WAL position and polls the standby until it has replayed it (every
  ~50 ms); the lag is that wait.
* **read-your-writes**: meanwhile, a probe writes one observation, then
  reads that object back with the ``X-ROAR-LSN`` the write returned (must
  never be stale: counted) and, as the control that shows staleness was
  possible, without it.

``replica_figures(...)`` returns (markdown, figures) for ``benchmarks.scale``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import httpx
import numpy as np
import psycopg

from benchmarks.api import OBJECTS, REPO, _environment, populated_server, replacement_latency
from benchmarks.common import record, stamp, table
from roar.api.serve import free_port
from roar.db import apikeys, replication, standby
from roar.settings import Settings

NAME = "bench"


def _reads(n: int = 512) -> list[bytes]:
    rng = np.random.default_rng(1)
    paths = [
        f"/v1/affordances?object=object-{k:04d}" if i % 2 else f"/v1/objects/object-{k:04d}"
        for i, k in enumerate(rng.integers(0, OBJECTS, n))
    ]
    return [f"GET {p} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode() for p in paths]


@contextmanager
def api(url: str, workers: int, **env: str) -> Iterator[int]:
    """`roar api`'s serving, as benchmarks.api starts it, with extra ROAR_* settings; yields the port."""
    port = free_port()
    run = (f"from roar.api.workers import serve; serve('127.0.0.1', {port}, {workers}, app='roar.api.app:serving_app', "
           "factory=True, log_level='warning', access_log=False)")  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", run], env=_environment(url, ROAR_API_POOL_SIZE="16", **env),
                            cwd=REPO)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the API did not start")
            time.sleep(0.2)
        yield port
    finally:
        proc.terminate()
        proc.wait()


def served_by(port: int, n: int = 50) -> dict[str, int]:
    """Who answered ``n`` plain reads (X-ROAR-Read-From): proof that the standby takes them."""
    counts: dict[str, int] = {}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}") as http:
        for k in range(n):
            who = http.get(f"/v1/objects/object-{k:04d}").headers.get("X-ROAR-Read-From", "?")
            counts[who] = counts.get(who, 0) + 1
    return counts


def _writer(port: int, key: str, stop: threading.Event, written: list[int]) -> None:
    headers = {"X-API-Key": key, "Content-Type": "application/json"}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=60) as http:
        batch = 0
        while not stop.is_set():
            rows = [{"kind": "action_object", "action": "cut", "object": f"load-{batch:05d}-{i:03d}",
                     "relation": bool(i % 2), "confidence": 0.9} for i in range(200)]  # fmt: skip
            http.post("/v1/observations", content=json.dumps({"observations": rows})).raise_for_status()
            written.append(len(rows))
            batch += 1


def _lag_probe(primary_url: str, standby_url: str, stop: threading.Event, lags: list[float]) -> None:
    with (
        psycopg.connect(primary_url, autocommit=True) as primary,
        psycopg.connect(standby_url, autocommit=True) as copy,
    ):
        while not stop.is_set():
            started = time.perf_counter()
            target = replication.wal_position(primary)
            while (replication.replayed_position(copy) or 0) < target:
                time.sleep(0.0005)
            lags.append(time.perf_counter() - started)
            time.sleep(0.05)


def _own_writes(port: int, key: str, stop: threading.Event, tally: dict[str, int]) -> None:
    """Write one observation, read it back with and without its position; count stale answers and who served."""
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers={"X-API-Key": key}, timeout=60) as http:
        k = 0
        while not stop.is_set():
            name = f"probe-{k:05d}"
            k += 1
            row = {"kind": "action_object", "action": "drop", "object": name, "relation": True, "confidence": 0.8}
            written = http.post("/v1/observations", json={"observations": [row]})
            written.raise_for_status()
            position = written.headers["X-ROAR-LSN"]
            for label, headers in (("with", {"X-ROAR-LSN": position}), ("without", {})):
                answer = http.get("/v1/affordances", params={"object": name}, headers=headers)
                fresh = answer.status_code == 200 and any(r["action"] == "drop" for r in answer.json())
                tally[f"{label} reads"] += 1
                tally[f"{label} stale"] += not fresh
                tally[f"{label} from standby"] += answer.headers.get("X-ROAR-Read-From", "").startswith("standby")


def replica_figures(
    seconds: float = 10.0, workers: int = 2, connections: int = 64, server: tuple[str, Path] | None = None
) -> tuple[str, dict]:
    """The figures on a populated server (``server``: (owner URL, data dir) of a running embedded one, or a new one)."""
    with nullcontext(server) if server is not None else populated_server() as (url, data_dir):
        settings = Settings(data_dir=data_dir, database_url=None, database_name="roar")
        with psycopg.connect(url) as conn:
            key = apikeys.create(conn, "benchmark-replicas")
        made = standby.start(settings, NAME)
        try:
            read_url = made.url(settings)
            assert read_url is not None
            load = _reads()
            with api(url, workers) as port:
                alone = replacement_latency(port, seconds, requests=load, connections=connections)
            with api(url, workers, ROAR_READ_URLS=read_url) as port:
                who = served_by(port)
                both = replacement_latency(port, seconds, requests=load, connections=connections)
                stop = threading.Event()
                written: list[int] = []
                lags: list[float] = []
                tally = {f"{a} {b}": 0 for a in ("with", "without") for b in ("reads", "stale", "from standby")}
                threads = [
                    threading.Thread(target=_writer, args=(port, key, stop, written)),
                    threading.Thread(target=_lag_probe, args=(url, made.url(settings, "postgres"), stop, lags)),
                    threading.Thread(target=_own_writes, args=(port, key, stop, tally)),
                ]
                for thread in threads:
                    thread.start()
                time.sleep(seconds)
                stop.set()
                for thread in threads:
                    thread.join()
        finally:
            standby.remove(settings, NAME)
    lag = np.array(lags) * 1000
    figures = {
        "primary_only": alone,
        "with_standby": both,
        "ratio": both["rate"] / alone["rate"],
        "served_by": who,
        "write_rows_per_s": sum(written) / seconds,
        "lag_ms": {
            "samples": len(lag),
            "p50": float(np.percentile(lag, 50)),
            "p99": float(np.percentile(lag, 99)),
            "max": float(lag.max()),
        },
        "own_writes": tally,
    }
    return _markdown(figures, connections, workers), figures


def _markdown(f: dict, connections: int, workers: int) -> str:
    load = f"GET /v1/affordances?object= and GET /v1/objects/{{name}}, {connections} connections, closed loop"
    reads = table(
        ["reads", "requests", "throughput", "p50", "p99", "errors"],
        [[label, r["requests"], f"{r['rate']:.0f}/s", f"{r['p50']:.1f} ms", f"{r['p99']:.1f} ms", r["errors"]]
         for label, r in (("primary only", f["primary_only"]), ("one local standby (ROAR_READ_URLS)",
                                                                 f["with_standby"]))],
    )  # fmt: skip
    served = ", ".join(f"{who}: {n}" for who, n in sorted(f["served_by"].items()))
    t, lag = f["own_writes"], f["lag_ms"]
    rest = table(
        ["figure", "value"],
        [
            ["read throughput, one standby / primary only", f"{f['ratio']:.2f}"],
            ["who answered 50 plain reads (X-ROAR-Read-From)", served],
            ["write load during the lag probe (POST /v1/observations, 200 rows a batch)",
             f"{f['write_rows_per_s']:,.0f} rows/s"],
            [f"replica lag under that load: p50 / p99 / max ({lag['samples']} probes)",
             f"{lag['p50']:.1f} / {lag['p99']:.1f} / {lag['max']:.1f} ms"],
            ["own write read back with X-ROAR-LSN: stale answers (must be 0)",
             f"**{t['with stale']}** of {t['with reads']} ({t['with from standby']} answered by the standby)"],
            ["control, the same read without X-ROAR-LSN: stale answers",
             f"{t['without stale']} of {t['without reads']} ({t['without from standby']} answered by the standby)"],
        ],
    )  # fmt: skip
    return f"### Reads: {load}; {workers} API worker(s)\n\n{reads}\n\n### Replicas\n\n{rest}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each run")
    parser.add_argument("--workers", type=int, default=2, help="uvicorn worker processes")
    parser.add_argument("--connections", type=int, default=64, help="keep-alive client connections of the read load")
    parser.add_argument("--record", action="store_true", help="write the tables into docs/benchmarks.md")
    args = parser.parse_args()
    busy = os.getloadavg()[0]
    text, _ = replica_figures(args.seconds, args.workers, args.connections)
    print(text)
    if args.record:
        command = f"python -m benchmarks.replicas --seconds {args.seconds:g} --workers {args.workers} --record"
        record(
            "replicas",
            f"## Read replicas (issue 16, part 3)\n\n{stamp(command)}\n\n"
            "1,000 objects × 20 action-roles; one local hot standby of the embedded server (`roar db replica "
            "start`, no replay delay) on the same machine: the standby, the primary, the API and the load "
            f"generator share the same cores, so the standby adds no capacity here. Load average when the run "
            f"started: {busy:.1f} (other processes on the machine count too).\n\n{text}",
        )


if __name__ == "__main__":
    main()
