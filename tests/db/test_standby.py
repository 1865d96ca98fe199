"""Local standbys of the embedded server (roar/db/standby.py), against real pg_basebackup and WAL replay."""

from __future__ import annotations

import psycopg
import pytest

from roar.db import replication, standby
from roar.settings import Settings
from tests.standbys import primary_position, standby_of, url_on, wait_replayed


def test_a_standby_replays_what_the_primary_commits_and_the_primary_reports_it(pg_server):
    settings = pg_server.settings
    with standby_of(pg_server, delay=0.5) as made:
        assert made.running and not made.promoted and made.delay_ms == 500
        assert made.url(settings) == f"postgresql://roar_client@/{settings.database_name}?host={made.socket_dir}"
        with psycopg.connect(pg_server.maintenance_url, autocommit=True) as primary:
            primary.execute("CREATE TABLE IF NOT EXISTS replicated (n int)")
            primary.execute("INSERT INTO replicated VALUES (1)")
        wait_replayed(made, primary_position(pg_server))
        with psycopg.connect(url_on(made, "postgres", "postgres")) as copy:
            assert copy.execute("SELECT count(*) FROM replicated").fetchone() == (1,)
            in_recovery, _, delay = replication.replay_state(copy)
            assert in_recovery and delay.total_seconds() == 0.5
            with pytest.raises(psycopg.errors.ReadOnlySqlTransaction):
                copy.execute("INSERT INTO replicated VALUES (2)")
        found = standby.report(settings)
        assert found.primary_running and not found.orphan_slots
        (listed, sender), *_ = [(s, r) for s, r in found.standbys if s.name == made.name]
        assert listed.running and sender is not None and sender.state == "streaming"
        with psycopg.connect(pg_server.maintenance_url, autocommit=True) as primary:
            primary.execute("DROP TABLE replicated")


def test_a_stopped_standby_keeps_its_slot_and_catches_up_when_started_again(pg_server):
    settings = pg_server.settings
    with standby_of(pg_server) as made:
        assert standby.stop(settings, made.name) and not standby.stop(settings, made.name)
        assert not standby.describe(settings, made.name).running
        with psycopg.connect(pg_server.maintenance_url, autocommit=True) as primary:
            assert replication.slot_exists(primary, made.slot)  # the WAL it misses stays on the primary
            primary.execute("CREATE TABLE while_stopped (n int)")
        again = standby.start(settings, made.name, delay=0)
        wait_replayed(again, primary_position(pg_server))
        with psycopg.connect(url_on(again, "postgres", "postgres")) as copy:
            assert copy.execute("SELECT to_regclass('while_stopped') IS NOT NULL").fetchone() == (True,)
        with psycopg.connect(pg_server.maintenance_url, autocommit=True) as primary:
            primary.execute("DROP TABLE while_stopped")


def test_start_stop_promote_and_remove_refuse_what_cannot_be_done(pg_server):
    settings = pg_server.settings
    with pytest.raises(standby.StandbyError, match="not a standby name"):
        standby.start(settings, "../escape")
    with pytest.raises(standby.StandbyError, match="no standby named 'nope'"):
        standby.stop(settings, "nope")
    with standby_of(pg_server) as made:
        with pytest.raises(standby.StandbyError, match="already running"):
            standby.start(settings, made.name)
        with pytest.raises(standby.StandbyError, match="0 to 86400 seconds"):
            standby.start(settings, made.name, delay=-1)
        assert standby.promote(settings, made.name), "the slot goes with the promotion"
        promoted = standby.describe(settings, made.name)
        assert promoted.promoted and promoted.running
        with psycopg.connect(url_on(promoted, "postgres", "postgres")) as copy:
            assert replication.replay_state(copy)[0] is False
        with pytest.raises(standby.StandbyError, match="promoted already"):
            standby.promote(settings, made.name)
        standby.stop(settings, made.name)
        with pytest.raises(standby.StandbyError, match="no longer follows the primary"):
            standby.start(settings, made.name)
        assert standby.remove(settings, made.name)
        assert made.name not in {s.name for s in standby.standbys(settings)}
        with psycopg.connect(pg_server.maintenance_url, autocommit=True) as primary:
            assert not replication.slot_exists(primary, made.slot)


def test_without_a_running_primary_or_with_a_server_of_ones_own_there_is_no_standby(tmp_path):
    with pytest.raises(standby.PrimaryNotRunning, match="start it with `roar db start`"):
        standby.start(Settings(data_dir=tmp_path, database_url=None), "r1")
    with pytest.raises(standby.StandbyError, match="ROAR_DATABASE_URL is set"):
        standby.start(Settings(data_dir=tmp_path, database_url="postgresql://x@h/db"), "r1")
    assert standby.standbys(Settings(data_dir=tmp_path, database_url=None)) == []
