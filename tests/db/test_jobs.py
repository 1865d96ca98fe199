"""Claims and the runs an earlier claim left running: each is ended with what really happened (issue 23, 12)."""

from __future__ import annotations

import socket

import pytest

from roar.db import jobs
from roar.db.connect import connect

ME = "this-host:1"
SINCE_THE_SERVER_STARTED = "pg_postmaster_start_time() + (now() - pg_postmaster_start_time()) / 2"


def dead_local_worker() -> str:
    """A worker id of this host whose process does not exist (pids are below 2**22 on Linux)."""
    return f"{socket.gethostname()}:{2**22 + 7}"


@pytest.mark.parametrize(
    ("holder", "heartbeat", "timeout", "reason"),
    [
        (dead_local_worker(), "now()", 30.0, "its worker died ("),
        # issue 23: after `roar db stop` / `start` a live worker's run was reported as "its worker died"
        ("other-host:42", "pg_postmaster_start_time() - interval '5 minutes'", 30.0,
         "the claim of other-host:42 expired while the database was away (it started again at "),
        ("other-host:42", SINCE_THE_SERVER_STARTED, 0.001,
         "the claim of other-host:42 expired: no heartbeat for more than 0.001 s"),
        (ME, "now()", 30.0, f"this worker ({ME}) lost its connection to the database during the run"),
    ],
)  # fmt: skip
def test_a_run_left_running_is_ended_with_what_happened(db, holder, heartbeat, timeout, reason):
    with connect(db, "owner") as owner:
        owner.execute("INSERT INTO roar.change (table_name, op, keys) VALUES ('roar.interaction', 'INSERT', '{}')")
        owner.execute(f"UPDATE roar.refit_job SET worker = %s, claimed_at = {heartbeat}, heartbeat_at = {heartbeat} "
                      "WHERE table_name = 'roar.interaction'", (holder,))  # fmt: skip
        run = owner.execute("INSERT INTO roar.model_run (table_name, learner, worker) VALUES ('roar.interaction', "
                            "'t', %s) RETURNING id", (holder,)).fetchone()[0]  # fmt: skip
        owner.commit()
    with connect(db, "learner") as conn:
        claimed = jobs.claim(conn, ME, timeout)
        assert claimed is not None and claimed.table_name == "roar.interaction" and claimed.abandoned == 1
        status, why = conn.execute("SELECT status, metrics->>'reason' FROM roar.model_run WHERE id = %s",
                                   (run,)).fetchone()  # fmt: skip
    assert status == "abandoned" and why.startswith(reason), why
    assert claimed.reasons == (why,)
