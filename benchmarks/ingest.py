"""Ingest through the checked path against a raw COPY of the same file on the same server, in the same run.

Run: ``python -m benchmarks.ingest [--sizes 200000,1000000] [--record]``

On a fresh embedded PostgreSQL, migrated and otherwise empty, for each size:

* **floor** -- ``COPY ... FROM STDIN (FORMAT csv, HEADER)`` of the file into an unconstrained table of text
  columns: what the server does with the bytes and nothing else;
* **floor** -- those rows, typed, by one ``INSERT ... SELECT`` into a bare copy of ``roar.action_object`` (its
  indexes, CHECKs and identity; no foreign keys, no triggers, no ``ON CONFLICT``): the table's own write;
* ``roar import FILE --into action_object`` as a user runs it (a new process: the CLI's start is included);
* ``POST /v1/observations`` (``roar api``, one client, batches of 50,000 rows encoded before the clock starts)
  of the same rows on other objects.

Each checked path must store every row (counted after it) and its outbox entries must stand for every cell
(what the learning loop reads: one entry per cell, or one per statement of more than
``roar.outbox_cell_limit()`` cells, migration 0022). Then the same file with a bad last row must be
refused whole, naming its line, with nothing written. Targets (issue 26): at least 100,000 rows/s and 0.10
of the raw COPY.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psycopg

from benchmarks.api import _environment, start_api
from benchmarks.common import record, stamp, table
from roar.api.serve import free_port
from roar.db import apikeys, embedded, migrate
from roar.settings import Settings

ACTION_ROLES = [("cut", None), ("cut", "with"), ("pour", None), ("pour", "into"), ("stir", None),
                ("stir", "with"), ("place", "on"), ("place", "in"), ("roll", None), ("mix", "with")]  # fmt: skip
BATCH = 50_000
TARGET_RATE, TARGET_RATIO = 100_000, 0.10


def write_file(path: Path, rows: int, prefix: str, bad_last: bool = False) -> None:
    """``rows`` affordance rows on rows / 10 objects named ``prefix-N``; the last one unknown when ``bad_last``."""
    with path.open("w") as out:
        out.write("action,role,object,relation,confidence\n")
        for k in range(rows):
            action, role = ACTION_ROLES[k % 10]
            if bad_last and k == rows - 1:
                action = "juggle"
            out.write(f"{action},{role or ''},{prefix}-{k // 10:07d},{'true' if k % 3 else 'false'},0.9\n")


def raw_copy(url: str, path: Path) -> tuple[float, float]:
    """Seconds to COPY the file into an unconstrained table (created and dropped around it), and seconds to
    INSERT those rows, typed and in key order, into a bare copy of ``roar.action_object``: its indexes, CHECKs,
    defaults and identity, but no foreign keys, triggers (so no outbox) or ``ON CONFLICT`` -- the table's own
    write, which the checked paths cannot go below."""
    with psycopg.connect(url) as conn:
        conn.execute("CREATE TABLE raw_ingest (action text, role text, object text, relation text, confidence text)")
        conn.execute("CREATE TABLE bare_ingest (LIKE roar.action_object INCLUDING ALL)")
        conn.commit()
        started = time.perf_counter()
        with path.open("rb") as handle, conn.cursor().copy(
            "COPY raw_ingest FROM STDIN (FORMAT csv, HEADER)"
        ) as copy:
            while chunk := handle.read(2**20):
                copy.write(chunk)
        conn.commit()
        elapsed = time.perf_counter() - started
        started = time.perf_counter()
        conn.execute(
            "INSERT INTO bare_ingest (action, role, object, relation, confidence) "
            "SELECT action, nullif(role, ''), object, relation::boolean, confidence::real FROM raw_ingest "
            "ORDER BY object, action, 2"  # the unique key's order (roar.tables.ACTION_OBJECT.unique_key)
        )
        conn.commit()
        bare = time.perf_counter() - started
        conn.execute("DROP TABLE raw_ingest, bare_ingest")
        conn.commit()
    return elapsed, bare


def outbox_mark(url: str) -> int:
    """The newest outbox entry so far: what a path then writes comes after it."""
    with psycopg.connect(url) as conn:
        (mark,) = conn.execute("SELECT coalesce(max(id), 0) FROM roar.change").fetchone() or (0,)
        return int(mark)


def stored(url: str, prefix: str, since: int) -> tuple[int, int]:
    """(rows of ``prefix``'s objects, changed cells the outbox entries after ``since`` stand for).

    An entry stands for one cell, or for every cell of a statement beyond ``roar.outbox_cell_limit()``
    (migration 0022): its ``rows``."""
    with psycopg.connect(url) as conn:
        kept, cells = conn.execute(
            "SELECT (SELECT count(*) FROM roar.action_object WHERE object LIKE %(p)s), "
            "(SELECT coalesce(sum(rows), 0)::bigint FROM roar.change WHERE id > %(since)s "
            "AND table_name = 'roar.action_object')",
            {"p": f"{prefix}-%", "since": since},
        ).fetchone() or (0, 0)
        return int(kept), int(cells)


def cli_import(url: str, path: Path) -> tuple[float, subprocess.CompletedProcess]:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "roar.cli", "import", str(path), "--into", "action_object"],
                          env=_environment(url), capture_output=True, text=True)  # fmt: skip
    return time.perf_counter() - started, done


def rest_bulk(port: int, key: str, rows: int, prefix: str) -> float:
    records = [
        {"kind": "action_object", "action": ACTION_ROLES[k % 10][0], "role": ACTION_ROLES[k % 10][1],
         "object": f"{prefix}-{k // 10:07d}", "relation": bool(k % 3), "confidence": 0.9}
        for k in range(rows)
    ]  # fmt: skip
    bodies = [json.dumps({"observations": records[i : i + BATCH]}).encode() for i in range(0, rows, BATCH)]
    del records
    headers = {"X-API-Key": key, "Content-Type": "application/json"}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=900) as http:
        started = time.perf_counter()
        for body in bodies:
            http.post("/v1/observations", content=body).raise_for_status()
        return time.perf_counter() - started


def measure(url: str, port: int, key: str, rows: int, tmp: Path) -> dict:
    tag = f"{rows // 1000}k"
    path = tmp / f"ingest-{tag}.csv"
    write_file(path, rows, f"file{tag}")
    floor, bare = raw_copy(url, path)
    mark = outbox_mark(url)
    seconds, done = cli_import(url, path)
    if done.returncode != 0:
        raise RuntimeError(f"roar import failed: {done.stdout}{done.stderr}")
    file_rows, file_outbox = stored(url, f"file{tag}", mark)
    mark = outbox_mark(url)
    rest = rest_bulk(port, key, rows, f"rest{tag}")
    rest_rows, rest_outbox = stored(url, f"rest{tag}", mark)
    bad = tmp / f"bad-{tag}.csv"
    write_file(bad, rows, f"bad{tag}", bad_last=True)
    mark = outbox_mark(url)
    refused_in, refused = cli_import(url, bad)
    named = refused.returncode != 0 and f"{bad}:{rows + 1}: unknown action 'juggle'" in refused.stdout + refused.stderr
    path.unlink()
    bad.unlink()
    return {"rows": rows, "floor": floor, "bare": bare, "import": seconds, "rest": rest, "file_rows": file_rows,
            "file_outbox": file_outbox, "rest_rows": rest_rows, "rest_outbox": rest_outbox,
            "refused": named and stored(url, f"bad{tag}", mark) == (0, 0), "refused_in": refused_in}  # fmt: skip


def _rows(r: dict) -> list[list[object]]:
    n = r["rows"]
    floor = n / r["floor"]

    def row(label: str, seconds: float, kept: int, outbox: int) -> list[object]:
        rate = n / seconds
        met = rate >= TARGET_RATE and rate / floor >= TARGET_RATIO
        return [f"{label}, {n:,} rows", f"{seconds:.1f} s", f"{rate:,.0f}", f"{rate / floor:.3f}",
                f"{kept:,} / {outbox:,}", "met" if met else "NOT met"]  # fmt: skip

    return [
        [f"floor: raw COPY into an unconstrained table, {n:,} rows", f"{r['floor']:.1f} s", f"{floor:,.0f}",
         "1.000", "-", "-"],
        [f"floor: INSERT of the typed rows into a bare copy of roar.action_object (its indexes and CHECKs; no "
         f"foreign keys, triggers or ON CONFLICT), {n:,} rows", f"{r['bare']:.1f} s", f"{n / r['bare']:,.0f}",
         f"{n / r['bare'] / floor:.3f}", "-", "-"],
        row("`roar import`", r["import"], r["file_rows"], r["file_outbox"]),
        row("POST /v1/observations (batches of 50,000)", r["rest"], r["rest_rows"], r["rest_outbox"]),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="200000,1000000")
    parser.add_argument("--record", action="store_true", help="write the results into docs/benchmarks.md")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    command = "python -m benchmarks.ingest" + (f" --sizes {args.sizes}" if args.sizes != "200000,1000000" else "")
    header = stamp(command + " --record")
    started = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        settings = Settings(data_dir=tmp / "server", database_url=None, database_name="roar")
        url = embedded.start(settings)
        try:
            migrate.upgrade(url)
            with psycopg.connect(url) as conn:
                key = apikeys.create(conn, "benchmark")
            port = free_port()
            api = start_api(url, port, 1)
            try:
                for rows in sizes:
                    results.append(measure(url, port, key, rows, tmp))
                    print(json.dumps(results[-1]), flush=True)
            finally:
                api.terminate()
                api.wait(30)
        finally:
            embedded.stop(settings)
    lines = [row for r in results for row in _rows(r)]
    refusals = "; ".join(
        f"{r['rows']:,} rows: "
        + (f"refused whole, naming line {r['rows'] + 1:,}" if r["refused"] else "NOT refused as required")
        + f" in {r['refused_in']:.1f} s"
        for r in results
    )
    markdown = "\n\n".join([
        "## Ingest through the checked path (issue 26)",
        f"{header} Run time {time.perf_counter() - started:.0f} s.",
        table(["path", "time", "rows/s", "ratio to raw COPY", "rows stored / cells in the outbox",
               f"target ≥ {TARGET_RATE:,} rows/s and ≥ {TARGET_RATIO:.2f}× raw COPY"], lines),
        f"A file whose last row names an unknown action: {refusals}; nothing of it stored.",
    ])
    print(markdown)
    if args.record:
        record("ingest", markdown)


if __name__ == "__main__":
    main()
