"""The learning loop under load: commit-to-fresh latency and sustained concurrent use.

    python -m benchmarks.learning_loop [--trials 100] [--duration 120] [--record]

Runs its own embedded PostgreSQL in a temporary directory and a real
`roar worker` subprocess. Measures

* freshness: the time from the COMMIT of one observation to the moment another
  connection sees it covered by a finished refit (the outbox entry is marked
  processed in the same transaction that writes the predictions), on the
  83 × 83 stack matrix with 10 % observed, and once on 1000 objects × 200
  action-roles with 5 % observed, with the worker's peak memory;
* sustained load: 4 client processes inserting observations at 1000 rows/s in
  total while 4 others query roar.affordance; client errors, lost outbox
  entries, query latency percentiles, and the time to converge after the load.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
import psycopg

from benchmarks.common import record, stamp, table
from roar.db import embedded, migrate
from roar.db.connect import with_user
from roar.learners.datasets import make_stacking_matrix
from roar.settings import Settings


def start_worker(url: str, **env: str) -> subprocess.Popen:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    environment.update(ROAR_DATABASE_URL=url, ROAR_WORKER_POLL_INTERVAL="1", ROAR_WORKER_DEBOUNCE="0.02", **env)
    return subprocess.Popen(
        [sys.executable, "-m", "roar.cli", "worker"],
        env=environment,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def wait_fresh(conn: psycopg.Connection, timeout: float = 120.0, every: float = 0.005, sample=lambda: None) -> float:
    """Seconds until no outbox entry is pending (every committed change covered by a finished run).

    ``sample`` is called at every poll (the large benchmark records the worker's memory there).
    """
    started = time.perf_counter()
    while time.perf_counter() - started < timeout:
        sample()
        pending = conn.execute("SELECT count(*) FROM roar.change WHERE processed_run IS NULL").fetchone()[0]
        conn.rollback()
        if pending == 0:
            return time.perf_counter() - started
        time.sleep(every)
    raise TimeoutError("the worker did not catch up")


def commit_to_fresh(conn: psycopg.Connection, statement: str, params: tuple) -> float:
    """Insert one observation, COMMIT, and time until its outbox entry is covered by a finished refit."""
    started = time.perf_counter()
    conn.execute(statement, params)
    conn.commit()
    (change_id,) = conn.execute("SELECT max(id) FROM roar.change").fetchone()  # the only writer is us
    conn.rollback()
    while True:
        (done,) = conn.execute("SELECT processed_run FROM roar.change WHERE id = %s", (change_id,)).fetchone()
        conn.rollback()
        if done is not None:
            return time.perf_counter() - started
        time.sleep(0.002)


def stack_freshness(url: str, trials: int) -> tuple[str, dict]:
    data = make_stacking_matrix(83, noise=0.05, random_state=2026)
    pairs, effects = data.pairs(), data.effect.ravel()
    order = np.random.default_rng(0).permutation(len(pairs))
    observed = order[: int(0.10 * len(pairs))]
    client = with_user(url, "roar_client")
    with psycopg.connect(client) as conn:
        with conn.cursor().copy(
            "COPY roar.interaction (action, object, other_object, effect, source) FROM STDIN"
        ) as cp:
            for i in observed:
                b, a = pairs[i]
                cp.write_row(("stack", data.objects[b], data.objects[a], effects[i], "sim"))
        conn.commit()
    worker = start_worker(url)
    try:
        with psycopg.connect(client) as conn:
            wait_fresh(conn)
            latencies = []
            for trial, i in enumerate(order[len(observed) : len(observed) + trials]):
                b, a = pairs[i]
                latencies.append(
                    commit_to_fresh(
                        conn,
                        "INSERT INTO roar.interaction (action, object, other_object, effect, source) "
                        "VALUES ('stack', %s, %s, %s, 'sim')",
                        (data.objects[b], data.objects[a], effects[i]),
                    )
                )
                if trial == 0:
                    time.sleep(0.2)
            runs = conn.execute(
                "SELECT avg((metrics->'timings'->>'fit')::float), avg((metrics->'timings'->>'write')::float) "
                "FROM roar.model_run WHERE status = 'finished'"
            ).fetchone()
    finally:
        worker.terminate()
        worker.wait()
    lat = np.array(latencies)
    stats = {
        "p50": float(np.percentile(lat, 50)),
        "p95": float(np.percentile(lat, 95)),
        "max": float(lat.max()),
        "fit": runs[0],
        "write": runs[1],
    }
    rows = [
        [
            "83 × 83 stack, 10 % observed",
            str(len(lat)),
            f"{stats['p50']:.3f} s",
            f"{stats['p95']:.3f} s",
            f"{stats['max']:.3f} s",
            f"{stats['fit']:.3f} s",
            f"{stats['write']:.3f} s",
        ]
    ]
    return table(["matrix", "trials", "p50", "p95", "max", "mean fit", "mean write"], rows), stats


def large_freshness(url: str) -> tuple[str, dict]:
    rng = np.random.default_rng(1)
    n_objects, n_cols = 1000, 200
    actions = [f"act{a:02d}" for a in range(50)]
    roles = [None, "with", "on", "from"]
    columns = [(a, r) for a in actions for r in roles]
    objects = [f"thing{i:04d}" for i in range(n_objects)]
    latent_o = rng.normal(size=(n_objects, 3))
    latent_c = rng.normal(size=(n_cols, 3))
    truth = (latent_o @ latent_c.T) > 0
    cells = rng.choice(n_objects * n_cols, int(0.05 * n_objects * n_cols), replace=False)
    owner = with_user(url, "postgres")
    with psycopg.connect(owner) as conn:
        conn.execute("INSERT INTO roar.action (name, roles) SELECT unnest(%s::text[]), '{with,on,from}'", (actions,))
        conn.commit()
    client = with_user(url, "roar_client")
    with psycopg.connect(client) as conn:
        with conn.cursor().copy("COPY roar.action_object (action, role, object, relation, source) FROM STDIN") as cp:
            for cell in cells:
                o, c = divmod(int(cell), n_cols)
                cp.write_row((columns[c][0], columns[c][1], objects[o], bool(truth[o, c]), "observed"))
        conn.commit()
    worker = start_worker(url)
    peaks = [0.0]
    try:
        with psycopg.connect(client) as conn:
            process = psutil.Process(worker.pid)

            def sample() -> None:
                peaks.append(process.memory_info().rss / 2**30)

            first = wait_fresh(conn, timeout=600, every=0.05, sample=sample)
            o, c = 7, 11
            started = time.perf_counter()
            conn.execute(
                "INSERT INTO roar.action_object (action, role, object, relation) VALUES (%s, %s, %s, %s) "
                "ON CONFLICT ON CONSTRAINT action_object_one_per_source DO UPDATE SET relation = NOT EXCLUDED.relation",
                (columns[c][0], columns[c][1], objects[o], bool(truth[o, c])),
            )
            conn.commit()
            wait_fresh(conn, timeout=600, every=0.05, sample=sample)
            refresh = time.perf_counter() - started
            run = conn.execute(
                "SELECT cells_predicted || ' / ' || coalesce(metrics->>'cells_written', '?'), "
                "(metrics->'timings'->>'fit')::float, (metrics->'timings'->>'write')::float "
                "FROM roar.model_run WHERE status = 'finished' ORDER BY id DESC LIMIT 1"
            ).fetchone()
    finally:
        worker.terminate()
        worker.wait()
    stats = {
        "first": first,
        "refresh": refresh,
        "peak_gib": max(peaks),
        "cells": run[0],
        "fit": run[1],
        "write": run[2],
    }
    rows = [
        [
            "1000 objects × 200 action-roles, 5 % observed",
            f"{first:.1f} s",
            f"{refresh:.1f} s",
            f"{run[1]:.1f} s / {run[2]:.1f} s",
            str(run[0]),
            f"{stats['peak_gib']:.2f} GiB",
        ]
    ]
    return table(
        ["matrix", "first fill", "commit → fresh", "fit / write", "cells predicted / rewritten", "worker peak RSS"],
        rows,
    ), stats


def _inserter(url: str, rate: float, duration: float, seed: int, queue) -> None:
    rng = np.random.default_rng(seed)
    errors, written = 0, 0
    actions = ["cut", "drop", "put", "stir", "pour"]
    with psycopg.connect(url) as conn:
        started = time.perf_counter()
        batch = 10
        while (elapsed := time.perf_counter() - started) < duration:
            due = int(elapsed * rate) - written
            if due < batch:
                time.sleep(batch / rate / 2)
                continue
            rows = [
                (actions[rng.integers(5)], f"load{seed}-{rng.integers(2000)}", bool(rng.integers(2)))
                for _ in range(batch)
            ]
            try:
                with conn.cursor() as cur:
                    cur.executemany(
                        "INSERT INTO roar.action_object (action, object, relation, source) "
                        "VALUES (%s, %s, %s, 'sim') ON CONFLICT ON CONSTRAINT action_object_one_per_source "
                        "DO UPDATE SET relation = EXCLUDED.relation",
                        rows,
                    )
                conn.commit()
                written += batch
            except psycopg.Error:
                conn.rollback()
                errors += 1
    queue.put(("insert", written, errors, []))


def _reader(url: str, duration: float, seed: int, queue) -> None:
    rng = np.random.default_rng(seed)
    latencies, errors = [], 0
    with psycopg.connect(url, autocommit=True) as conn:
        started = time.perf_counter()
        while time.perf_counter() - started < duration:
            t0 = time.perf_counter()
            try:
                conn.execute(
                    "SELECT object, relation, confidence, provenance FROM roar.affordance WHERE object = %s",
                    (f"load{rng.integers(4)}-{rng.integers(2000)}",),
                ).fetchall()
                latencies.append(time.perf_counter() - t0)
            except psycopg.Error:
                errors += 1
            time.sleep(0.005)
    queue.put(("query", len(latencies), errors, latencies))


def sustained(url: str, duration: float) -> tuple[str, dict]:
    client = with_user(url, "roar_client")
    worker = start_worker(url)
    queue: mp.Queue = mp.Queue()
    procs = [mp.Process(target=_inserter, args=(client, 250.0, duration, s, queue)) for s in range(4)]
    procs += [mp.Process(target=_reader, args=(client, duration, 10 + s, queue)) for s in range(4)]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    try:
        with psycopg.connect(client) as conn:
            converge = wait_fresh(conn, timeout=600)
            changes = conn.execute(
                "SELECT count(*) FROM roar.change WHERE table_name = 'roar.action_object'"
            ).fetchone()[0]
            unprocessed = conn.execute("SELECT count(*) FROM roar.change WHERE processed_run IS NULL").fetchone()[0]
            runs = conn.execute("SELECT count(*) FROM roar.model_run WHERE status = 'finished'").fetchone()[0]
    finally:
        worker.terminate()
        worker.wait()
    inserted = sum(r[1] for r in results if r[0] == "insert")
    insert_errors = sum(r[2] for r in results if r[0] == "insert")
    query_errors = sum(r[2] for r in results if r[0] == "query")
    latencies = np.concatenate([r[3] for r in results if r[0] == "query"] or [np.zeros(1)])
    stats = {
        "inserted": inserted,
        "rate": inserted / duration,
        "insert_errors": insert_errors,
        "query_errors": query_errors,
        "queries": len(latencies),
        "p50": float(np.percentile(latencies, 50)),
        "p99": float(np.percentile(latencies, 99)),
        "converge": converge,
        "unprocessed": unprocessed,
        "changes": changes,
        "runs": runs,
    }
    rows = [
        [
            f"{duration:.0f} s",
            f"{inserted} ({stats['rate']:.0f}/s)",
            str(insert_errors),
            str(stats["queries"]),
            str(query_errors),
            f"{1000 * stats['p50']:.1f} ms",
            f"{1000 * stats['p99']:.1f} ms",
            f"{changes} recorded, {unprocessed} unprocessed",
            str(runs),
            f"{converge:.1f} s",
        ]
    ]
    header = [
        "load",
        "observations inserted",
        "insert errors",
        "queries",
        "query errors",
        "query p50",
        "query p99",
        "outbox",
        "refits",
        "converged after load",
    ]
    return table(header, rows), stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--record", action="store_true")
    args = parser.parse_args()
    results = {}
    for name in ("stack", "large", "sustained"):
        with tempfile.TemporaryDirectory() as tmp:
            settings = Settings(data_dir=Path(tmp), database_url=None, database_name="roar")
            url = embedded.start(settings)
            try:
                migrate.upgrade(url)
                if name == "stack":
                    results[name] = stack_freshness(url, args.trials)
                elif name == "large":
                    results[name] = large_freshness(url)
                else:
                    results[name] = sustained(url, args.duration)
            finally:
                embedded.stop(settings)
        print(results[name][0] + "\n", flush=True)
    s, big, load = results["stack"][1], results["large"][1], results["sustained"][1]
    targets = [
        f"83 × 83 freshness p50 {s['p50']:.3f} s (target ≤ 0.5 s): {'met' if s['p50'] <= 0.5 else 'NOT met'}",
        f"83 × 83 freshness p95 {s['p95']:.3f} s (target ≤ 2 s): {'met' if s['p95'] <= 2 else 'NOT met'}",
        f"1000 × 200 commit → fresh {big['refresh']:.1f} s (target ≤ 30 s): "
        + ("met" if big["refresh"] <= 30 else "NOT met"),
        f"1000 × 200 worker peak memory {big['peak_gib']:.2f} GiB (target ≤ 4 GiB): "
        + ("met" if big["peak_gib"] <= 4 else "NOT met"),
        f"sustained: {load['rate']:.0f} inserts/s (target 1000/s), {load['insert_errors'] + load['query_errors']} "
        f"client errors, {load['unprocessed']} outbox entries left unprocessed, converged {load['converge']:.1f} s "
        f"after the load, query p99 {1000 * load['p99']:.1f} ms",
    ]
    print("\n".join(targets))
    if args.record:
        command = f"python -m benchmarks.learning_loop --trials {args.trials} --duration {args.duration:.0f} --record"
        record(
            "learning_loop",
            f"## Learning loop (issue 5)\n\n"
            f"{stamp(command)}"
            f"\nEach part runs on its own embedded PostgreSQL 18 with a real `roar worker` subprocess.\n\n"
            f"### Freshness: COMMIT of one observation → covered by a finished refit\n\n{results['stack'][0]}\n\n"
            f"{results['large'][0]}\n\n### Sustained load (4 inserting + 4 querying client processes)\n\n"
            f"{results['sustained'][0]}\n\n### Targets\n\n" + "\n".join(f"- {t}" for t in targets),
        )


if __name__ == "__main__":
    main()
