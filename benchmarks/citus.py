"""One PostgreSQL against a local Citus cluster, in the same run: `python -m benchmarks.scale --citus`.

The scale benchmark's learning-loop figures (import, first fit, 1,000 new
observations → fresh, the lookup of one object's 1,000 cells served from the
factors), then the REST API's reads and ingest, first on the embedded server,
then on a coordinator with two workers started by `roar db cluster start`'s
code (same data, same seed). All nodes share this one machine, so the cluster
adds no capacity here: the ratios show what distribution costs per operation,
and the per-node figures (rows, bytes, shards) are what the paper estimates
for 10 and 100 machines in docs/scaling.md start from.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import psycopg

from benchmarks.api import _observation_bodies, _post, start_api
from benchmarks.common import record, stamp, table
from benchmarks.scale import BATCH, _timings, measure
from roar.api.serve import free_port
from roar.db import apikeys, cluster, embedded, migrate
from roar.settings import Settings

INGEST_ROWS = 20_000
READS = 200


def api_figures(url: str, objects: int) -> dict[str, float]:
    """GET /v1/affordances?object= p50 over READS objects (one client), and POST /v1/observations rows/s."""
    with psycopg.connect(url) as conn:
        key = apikeys.create(conn, "benchmark")
        conn.commit()
    port = free_port("127.0.0.1")
    api = start_api(url, port, workers=1)
    try:
        rng = np.random.default_rng(7)
        names = [f"obj{i:06d}" for i in rng.choice(objects, READS, replace=False).tolist()]
        times = []
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
            http.get("/v1/affordances", params={"object": names[0]}).raise_for_status()
            for name in names:
                started = time.perf_counter()
                http.get("/v1/affordances", params={"object": name}).raise_for_status()
                times.append(time.perf_counter() - started)
        bodies = _observation_bodies("ingest", INGEST_ROWS, batch=5_000)
        started = time.perf_counter()
        _post(port, key, bodies)
        ingest = INGEST_ROWS / (time.perf_counter() - started)
    finally:
        api.terminate()
        api.wait()
    return {"read_p50": statistics.median(times) * 1e3, "read_p95": float(np.percentile(times, 95)) * 1e3,
            "ingest": ingest}  # fmt: skip


def per_node(url: str) -> list[tuple[str, int, int]]:
    """(node, shard placements, bytes) of the distributed and reference tables, per node."""
    with psycopg.connect(url) as conn:
        return [
            (f"{host}:{port}", int(n), int(size))
            for host, port, n, size in conn.execute(
                "SELECT nodename, nodeport, count(*), sum(shard_size) FROM citus_shards "
                "WHERE citus_table_type IN ('distributed', 'reference') GROUP BY 1, 2 ORDER BY 2"
            )
        ]


def _run(url: str, args: argparse.Namespace) -> dict:
    migrate.upgrade(url)
    figures = measure(url, args, np.random.default_rng(1))
    figures["api"] = api_figures(url, args.objects)
    return figures


def compare(args: argparse.Namespace) -> None:
    busy = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="roar-citus-bench-") as tmp:
        single = Settings(data_dir=Path(tmp) / "one", database_url=None, database_name="roar")
        url = embedded.start(single)
        try:
            one = _run(url, args)
        finally:
            embedded.stop(single)
        local = Settings(data_dir=Path(tmp) / "cluster", database_url=None, database_name="roar")
        made = cluster.start(local, 2)
        try:
            url = made.url(local.database_name)
            many = _run(url, args)
            nodes = per_node(url)
        finally:
            cluster.stop(local)
    text = _report(args, one, many, nodes, busy)
    print(text, flush=True)
    if args.record:
        command = f"python -m benchmarks.scale --citus --objects {args.objects} --record"
        record("citus", f"## One node against a Citus cluster (issue 25)\n\n{stamp(command)}\n\n{text}")


def _report(args: argparse.Namespace, one: dict, many: dict, nodes: list, busy: float) -> str:
    def row(label: str, a: float, b: float, unit: str, digits: int = 1) -> list[str]:
        return [label, f"{a:,.{digits}f} {unit}", f"{b:,.{digits}f} {unit}", f"{b / a:.2f}×"]

    rows = [
        row(f"import of {one['n_observed']:,} observations (roar import's path)", one["loaded"], many["loaded"], "s"),
        row("first fit + factors written (commit → fresh)", one["first_fit"], many["first_fit"], "s"),
        row(f"{BATCH:,} new observations → fresh", one["warm"], many["warm"], "s"),
        row(f"`roar.affordance WHERE object = $1` p50 ({args.columns:,} served cells)", one["served"]["p50"],
            many["served"]["p50"], "ms", 2),
        row("GET /v1/affordances?object= p50 (one client)", one["api"]["read_p50"], many["api"]["read_p50"], "ms", 2),
        row(f"POST /v1/observations, {INGEST_ROWS:,} rows in batches of 5,000", one["api"]["ingest"],
            many["api"]["ingest"], "rows/s", 0),
        ["accuracy on 20,000 unobserved cells", f"{one['quality']['accuracy']:.3f}",
         f"{many['quality']['accuracy']:.3f}", "same data, same model"],
    ]  # fmt: skip
    text = table(["figure", "one node", "Citus: coordinator + 2 workers", "cluster / one node"], rows)
    text += "\n\nThe worker's runs, one node:\n\n" + _timings(one["runs"])
    text += "\n\nThe worker's runs, Citus:\n\n" + _timings(many["runs"])
    placements = table(["node", "shard placements", "size"], [[n, c, f"{b / 2**20:,.1f} MiB"] for n, c, b in nodes])
    text += f"\n\nWhere the cluster keeps it ({args.objects:,} objects × {args.columns:,} columns):\n\n{placements}"
    text += (f"\n\nAll three nodes share one {os.cpu_count()}-core machine: the cluster adds no capacity here, so "
             "only the ratios mean anything. Load average when the run started: "
             f"{busy:.1f} (other processes on the machine count too).")  # fmt: skip
    return text

