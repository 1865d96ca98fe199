"""Web-scale affordances: 100,000 objects × 1,000 action-roles, 1 % observed, served from stored factors.

    python -m benchmarks.scale [--objects 100000] [--columns 1000] [--fraction 0.01] [--record]
    python -m benchmarks.scale --citus [--objects 20000] [--record]   # one node against a Citus cluster

Runs its own embedded PostgreSQL in a temporary directory and a real
`roar worker` subprocess. A planted matrix (objects and columns in 8 latent
classes each, a random rule true for 40 % of the class pairs, 5 % label
noise) is imported with `roar import`'s code path; then

* first fit + factors written: the worker's time from the import's commit
  to "fresh", and its peak memory (VmHWM);
* 1,000 new observations → fresh: one more batch, committed at once, while
  the same worker runs (the warm path: only the touched rows and columns
  are solved again, and only their factor rows rewritten);
* `SELECT … FROM roar.affordance WHERE object = $1` (all 1,000 cells of one
  object) as roar_client: p50 / p95 over 200 objects whose cells are served
  from the factors, beside the same query for objects whose cells are all
  materialised rows (the baseline: what every object cost when each cell had
  a row), as a ratio;
* the database size of predictions: roar.action_object and the factor
  tables, beside what 10⁸ predicted rows would take at the measured bytes
  per row;
* accuracy of 20,000 cells without a row, read back from roar.affordance,
  against the planted truth, beside always answering the most common value;
* then the read-replica figures of benchmarks/replicas.py (API reads with one
  local standby against the primary alone, replica lag under a write load,
  stale reads after one's own write), on the benchmarks' populated server.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
import psycopg

from benchmarks.common import record, stamp, table
from benchmarks.learning_loop import start_worker, wait_fresh
from benchmarks.replicas import replica_figures
from roar.db import embedded, migrate
from roar.db.connect import with_user
from roar.db.importer import import_records
from roar.settings import Settings

ROLES = ("with", "on", "from", "into")
LATENT = 8
NOISE = 0.05
BATCH = 1_000


def planted(n_objects: int, n_columns: int, seed: int = 0):
    """(object classes, column classes, rule): cell (i, j) is rule[class_i, class_j], flipped with 5 % noise."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, LATENT, n_objects), rng.integers(0, LATENT, n_columns), rng.random((LATENT, LATENT)) < 0.4


def column_names(n_columns: int) -> list[tuple[str, str]]:
    return [(f"act{j // len(ROLES):04d}", ROLES[j % len(ROLES)]) for j in range(n_columns)]


def draw_cells(n_objects: int, n_columns: int, n: int, rng: np.random.Generator, taken: set[int]) -> np.ndarray:
    """``n`` distinct cell keys (object × n_columns + column) not in ``taken``."""
    keys: set[int] = set()
    while len(keys) < n:
        for k in rng.integers(0, n_objects * n_columns, 2 * (n - len(keys))).tolist():
            if k not in taken and k not in keys:
                keys.add(k)
                if len(keys) == n:
                    break
    return np.array(sorted(keys), dtype=np.int64)


def records(keys: np.ndarray, n_columns: int, truth, columns, rng: np.random.Generator) -> list[dict]:
    lo, lc, rule = truth
    i, j = keys // n_columns, keys % n_columns
    value = rule[lo[i], lc[j]] ^ (rng.random(len(keys)) < NOISE)
    return [{"object": f"obj{a:06d}", "action": columns[b][0], "role": columns[b][1], "relation": bool(v)}
            for a, b, v in zip(i.tolist(), j.tolist(), value.tolist(), strict=True)]  # fmt: skip


def load(client: str, rows: list[dict], columns: list[tuple[str, str]]) -> None:
    with psycopg.connect(client) as conn:
        actions = sorted({a for a, _ in columns})
        conn.execute(
            "INSERT INTO roar.action (name, arity, roles, effects) SELECT a, 1, %s, '{}' FROM unnest(%s::text[]) a "
            "ON CONFLICT DO NOTHING",
            (list(ROLES), actions),
        )
        conn.commit()
        for start in range(0, len(rows), 200_000):
            import_records(conn, rows[start : start + 200_000], "action_object", "observed")
            conn.commit()


def lookup_latency(client: str, objects: list[str]) -> dict[str, float]:
    with psycopg.connect(client, prepare_threshold=0) as conn:
        query = "SELECT action, role, relation, confidence, provenance FROM roar.affordance WHERE object = %s"
        conn.execute(query, (objects[0],)).fetchall()  # plan cached, pages warm
        times, cells = [], 0
        for obj in objects:
            started = time.perf_counter()
            cells += len(conn.execute(query, (obj,)).fetchall())
            times.append(time.perf_counter() - started)
    return {"p50": statistics.median(times) * 1e3, "p95": float(np.percentile(times, 95)) * 1e3,
            "cells": cells / len(objects)}  # fmt: skip


def sizes(client: str) -> dict[str, float]:
    with psycopg.connect(client) as conn:
        row = conn.execute(
            "SELECT pg_total_relation_size('roar.action_object'), "
            "pg_total_relation_size('roar.affordance_object_factor') "
            "+ pg_total_relation_size('roar.affordance_column_factor') "
            "+ pg_total_relation_size('roar.affordance_model'), "
            "(SELECT count(*) FROM roar.action_object), "
            "(SELECT count(*) FROM roar.action_object WHERE source = 'predicted')"
        ).fetchone()
    table_bytes, factor_bytes, rows, predicted = row
    return {"table": table_bytes, "factors": factor_bytes, "rows": rows, "predicted": predicted,
            "per_row": table_bytes / max(rows, 1)}  # fmt: skip


def accuracy(client: str, truth, columns, n_columns: int, taken: set[int], rng) -> dict[str, float]:
    """Cells without a row, read back through roar.affordance, against the planted truth (noise-free)."""
    lo, lc, rule = truth
    keys = draw_cells(len(lo), n_columns, 20_000, rng, taken)
    objects = [f"obj{k // n_columns:06d}" for k in keys.tolist()]
    with psycopg.connect(client) as conn:
        answers = dict(
            ((o, a, r), rel)
            for o, a, r, rel in conn.execute(
                "SELECT object, action, role, relation FROM roar.affordance WHERE object = ANY(%s)",
                (sorted(set(objects)),),
            )
        )
        served = conn.execute("SELECT count(*) FROM roar.affordance_model").fetchone()[0]
    majority = rule[lo[:, None], lc[None, :]].mean() >= 0.5
    right, baseline = [], []
    for k, obj in zip(keys.tolist(), objects, strict=True):
        answer = answers.get((obj, *columns[k % n_columns]))
        if answer is None:  # an object never observed: ROAR has no factor for it, and says nothing
            continue
        truth_value = bool(rule[lo[k // n_columns], lc[k % n_columns]])
        right.append(answer == truth_value)
        baseline.append(majority == truth_value)
    return {"accuracy": float(np.mean(right)), "baseline": float(np.mean(baseline)), "served": served,
            "answered": len(right) / len(keys)}  # fmt: skip


def measure(url: str, args: argparse.Namespace, rng: np.random.Generator) -> dict:
    """The learning-loop figures on the (migrated) database at ``url``: import, first fit, warm refit, lookups."""
    truth, columns = planted(args.objects, args.columns), column_names(args.columns)
    n_observed = int(args.fraction * args.objects * args.columns)
    first = draw_cells(args.objects, args.columns, n_observed, rng, set())
    taken = set(first.tolist())
    client = with_user(url, "roar_client")
    started = time.perf_counter()
    load(client, records(first, args.columns, truth, columns, rng), columns)
    loaded = time.perf_counter() - started
    print(f"imported {n_observed:,} observations in {loaded:.0f} s", flush=True)
    worker = start_worker(url)
    process = psutil.Process(worker.pid)
    peak = [0]

    def sample() -> None:
        with contextlib.suppress(psutil.Error):
            peak[0] = max(peak[0], process.memory_info().rss)

    try:
        with psycopg.connect(client) as conn:
            first_fit = wait_fresh(conn, timeout=3600, every=0.5, sample=sample)
            print(f"first fit + factors written: {first_fit:.0f} s", flush=True)
            more = draw_cells(args.objects, args.columns, BATCH, rng, taken)
            taken |= set(more.tolist())
            import_records(conn, records(more, args.columns, truth, columns, rng), "action_object", "observed")
            conn.commit()
            committed = time.perf_counter()
            wait_fresh(conn, timeout=600, every=0.05, sample=sample)
            warm = time.perf_counter() - committed
            print(f"{BATCH} new observations → fresh: {warm:.1f} s", flush=True)
            runs = conn.execute(
                "SELECT metrics->'timings', metrics->'served', learner FROM roar.model_run "
                "WHERE table_name = 'roar.action_object' AND status = 'finished' ORDER BY id"
            ).fetchall()
            hot = [r[0] for r in conn.execute(
                "SELECT object FROM roar.action_object WHERE source = 'predicted' GROUP BY object "
                "HAVING count(*) >= %s ORDER BY object LIMIT 50", (args.columns // 2,))]  # fmt: skip
    finally:
        worker.terminate()
        worker.wait()
    cold = [f"obj{i:06d}" for i in rng.choice(args.objects, 200, replace=False).tolist()]
    return {
        "n_observed": n_observed, "loaded": loaded, "first_fit": first_fit, "warm": warm, "hwm": peak[0],
        "runs": runs, "served": lookup_latency(client, cold), "stored": lookup_latency(client, hot) if hot else None,
        "size": sizes(client), "quality": accuracy(client, truth, columns, args.columns, taken, rng),
    }  # fmt: skip


def report(args: argparse.Namespace, m: dict, busy: float) -> str:
    cells = args.objects * args.columns
    first_fit, warm, hwm, served_lookup, stored_lookup = m["first_fit"], m["warm"], m["hwm"], m["served"], m["stored"]
    size, quality = m["size"], m["quality"]
    rows = [
        ["first fit + factors written (commit of the import → fresh)", f"{first_fit:.0f} s",
         f"{'met' if first_fit <= 600 else 'NOT met'} (≤ 10 min)"],
        ["worker peak memory (RSS)", f"{hwm / 2**30:.2f} GiB", f"{'met' if hwm <= 8 * 2**30 else 'NOT met'} (≤ 8 GiB)"],
        [f"{BATCH:,} new observations → fresh", f"{warm:.1f} s", f"{'met' if warm <= 30 else 'NOT met'} (≤ 30 s)"],
        ["`roar.affordance WHERE object = $1`, served cells: p50 / p95",
         f"{served_lookup['p50']:.2f} / {served_lookup['p95']:.2f} ms ({served_lookup['cells']:.0f} cells)",
         f"{'met' if served_lookup['p50'] <= 5 else 'NOT met'} (p50 ≤ 5 ms)"],
    ]  # fmt: skip
    if stored_lookup:
        ratio = served_lookup["p50"] / stored_lookup["p50"]
        rows.append(["baseline: the same query, every cell a materialised row: p50 / p95",
                     f"{stored_lookup['p50']:.2f} / {stored_lookup['p95']:.2f} ms ({stored_lookup['cells']:.0f} "
                     f"cells)", f"served / materialised: {ratio:.2f}×"])  # fmt: skip
    estimate = size["per_row"] * cells
    rows += [
        ["roar.action_object (observed + materialised predictions)",
         f"{size['table'] / 2**20:,.0f} MiB, {size['rows']:,} rows ({size['predicted']:,} predicted)", ""],
        ["factor tables", f"{size['factors'] / 2**20:,.1f} MiB", ""],
        [f"a predicted row per cell ({cells:,} at {size['per_row']:.0f} B/row, estimate)",
         f"{estimate / 2**30:,.1f} GiB", f"stored: {(size['table'] + size['factors']) / estimate:.2%} of it"],
        [f"accuracy of the {quality['answered']:.0%} of 20,000 random unobserved cells that ROAR answers "
         "(the others: objects never observed)", f"{quality['accuracy']:.3f}",
         f"always the most common value: {quality['baseline']:.3f}"],
    ]  # fmt: skip
    text = table(["figure", "measured", "target / baseline"], rows)
    text += f"\n\nImport of the {m['n_observed']:,} observations: {m['loaded']:.0f} s. The worker's runs:\n\n"
    text += _timings(m["runs"])
    text += f"\n\nLoad average when the run started: {busy:.1f} (other processes on the machine count too)."
    return text


def _timings(runs: list) -> str:
    return "\n".join(
        f"- run {n + 1} ({learner}): {', '.join(f'{k} {v:.1f} s' for k, v in (t or {}).items())}; "
        f"served: {s.get('materialised_cells') if s else '—'} materialised cells, "
        f"{s.get('factor_rows_written') if s else '—'} factor rows written"
        for n, (t, s, learner) in enumerate(runs)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", type=int, default=None, help="default 100,000 (20,000 with --citus)")
    parser.add_argument("--columns", type=int, default=1_000)
    parser.add_argument("--fraction", type=float, default=0.01)
    parser.add_argument("--replica-seconds", type=float, default=10.0,
                        help="length of each read-replica run (0: leave the replica figures out)")  # fmt: skip
    parser.add_argument("--citus", action="store_true",
                        help="one node, then a local Citus cluster (a coordinator, two workers)")  # fmt: skip
    parser.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    args = parser.parse_args()
    if args.citus:
        from benchmarks.citus import compare

        args.objects = args.objects or 20_000
        compare(args)
        return
    args.objects = args.objects or 100_000
    busy = os.getloadavg()[0]
    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), database_url=None, database_name="roar")
        url = embedded.start(settings)
        try:
            migrate.upgrade(url)
            figures = measure(url, args, rng)
        finally:
            embedded.stop(settings)
    text = report(args, figures, busy)
    print(text, flush=True)
    if args.replica_seconds > 0:
        replicas, _ = replica_figures(args.replica_seconds)
        text += ("\n\n1,000 objects × 20 action-roles; one local hot standby of the embedded server on the same "
                 "machine, so it adds no capacity here: the ratio shows what routing costs."
                 f"\n\n{replicas}")  # fmt: skip
        print(replicas)
    if args.record:
        command = "python -m benchmarks.scale --record"
        record("scale", f"## Web-scale affordances (issue 16)\n\n{stamp(command)}\n\n{text}")


if __name__ == "__main__":
    main()
