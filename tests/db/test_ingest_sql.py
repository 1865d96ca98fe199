"""Migration 0017: the rule functions inlined, the name rule's ASCII fast path equal to the whole rule."""

from __future__ import annotations

import string

import psycopg
import pytest

from roar.db.connect import connect

INLINED = ("clean_name", "valid_confidence", "finite", "sources", "observation_sources", "confidence_range")


@pytest.fixture
def client(db):
    with connect(db, "client") as conn:
        yield conn


def _names() -> list[str]:
    """Plain names the fast path takes, and their near misses the whole rule must decide."""
    printable = [chr(c) for c in range(0x20, 0x7F)]
    words = ["knife", "big knife", "cup-large", "s_1", "a'b", "x=y", "'=x", "[z]", "~", "@", "a b c"]
    misses = ["Knife", " knife", "knife ", "big  knife", "big\tknife", "ＫＮＩＦＥ", "cafe\u0301", "caf\u00e9",
              "\u200bknife", "kni\u00adfe", "", " ", "\t", "a\u00a0b", "a\nb", "\x7f"]  # fmt: skip
    pairs = [a + b for a in printable for b in string.ascii_lowercase[:3] + " A~"]
    return printable + words + misses + pairs


def test_the_fast_path_of_clean_name_equals_the_whole_rule(client):
    names = _names()
    differ = client.execute(
        "SELECT x, roar.clean_name(x), roar.clean_name_unicode(x) FROM unnest(%s::text[]) AS x "
        "WHERE roar.clean_name(x) IS DISTINCT FROM roar.clean_name_unicode(x)",
        (names,),
    ).fetchall()
    assert differ == []
    taken = client.execute(  # the fast path is really taken for the plain names
        "SELECT count(*) FROM unnest(%s::text[]) AS x WHERE roar.clean_name(x) = x", (names,)
    ).fetchone()[0]
    assert taken > len(names) // 2


def test_the_rule_functions_run_without_a_search_path_of_their_own_and_inline(client):
    configs = dict(
        client.execute(
            "SELECT p.proname, p.proconfig FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace "
            "WHERE n.nspname = 'roar' AND p.proname = ANY (%s)",
            ([*INLINED, "clean_name_unicode"],),
        ).fetchall()
    )
    assert {name for name, config in configs.items() if config is None} == set(INLINED)
    assert configs["clean_name_unicode"] == ["search_path=pg_catalog, pg_temp"]
    client.execute("CREATE TEMP TABLE v (x text, y double precision)")
    plan = client.execute("EXPLAIN (VERBOSE, COSTS OFF) SELECT roar.clean_name(x), roar.valid_confidence(y) FROM v")
    plan = plan.fetchall()
    text = "\n".join(line for (line,) in plan)
    assert "clean_name_unicode" in text and "roar.clean_name(" not in text  # inlined into the statement
    assert "valid_confidence" not in text


def test_a_hostile_search_path_changes_none_of_the_rules(client):
    client.execute("CREATE FUNCTION public.lower(text) RETURNS text LANGUAGE sql AS $$ SELECT 'pwned' $$")
    client.execute(
        "CREATE FUNCTION public.eq(double precision, double precision) RETURNS boolean LANGUAGE sql "
        "AS $$ SELECT true $$"
    )
    client.execute("CREATE OPERATOR public.= (LEFTARG = double precision, RIGHTARG = double precision, "
                   "FUNCTION = public.eq)")  # fmt: skip
    client.execute("SET search_path = public, pg_catalog")
    assert client.execute(
        "SELECT roar.clean_name('Big  Knife'), roar.clean_name('cup'), roar.finite('NaN'), "
        "roar.valid_confidence(2), roar.observation_sources()"
    ).fetchone() == ("big knife", "cup", False, False, ["observed", "mined", "planner", "sim", "wordnet"])
    with pytest.raises(psycopg.errors.CheckViolation):
        client.execute("INSERT INTO roar.object_feature (object, feature, value) VALUES ('cup', 'height', 'NaN')")


def test_the_migration_goes_down_and_up_again(db):
    """Downgrading 0017 gives the rule functions their own search_path again, and clean_name its one body."""
    from alembic import command

    from roar.db import migrate

    url = db.database_url
    config = migrate._config()
    with migrate._engine(url).begin() as conn:
        config.attributes["connection"] = conn
        command.downgrade(config, "0016")

    def state() -> tuple[object, int, str]:
        with psycopg.connect(url) as conn:
            config = conn.execute("SELECT proconfig FROM pg_proc WHERE oid = 'roar.clean_name(text)'::regprocedure")
            unicode = conn.execute("SELECT count(*) FROM pg_proc WHERE proname = 'clean_name_unicode'").fetchone()
            cleaned = conn.execute("SELECT roar.clean_name(' ＢＩＧ  Knife ')").fetchone()
            return config.fetchone()[0], unicode[0], cleaned[0]

    assert state() == (["search_path=pg_catalog, pg_temp"], 0, "big knife")
    migrate.upgrade(url)
    assert state() == (None, 1, "big knife")
