"""The Citus check (roar/db/citus.py): ROAR's schema under the plan of docs/scaling.md, and the rules themselves.

These run on one PostgreSQL: they pin what the check finds in the real schema
(what roar.db.distribution works around: docs/scaling.md), and show on
made-up tables that each rule fires where Citus refuses, and only there.
tests/citus/test_static_check.py shows the same made-up tables to a real
Citus: each finding refused, everything else accepted.
"""

from __future__ import annotations

import psycopg
import pytest

from roar.db import citus

KNOWLEDGE = ("roar.action_object", "roar.interaction", "roar.object_feature")

EXPECTED = {
    # what roar.db.distribution changes under Citus: the cascade on the distribution column goes (renames refused)
    ("foreign-key", "roar.action_object action_object_object_fkey → roar.object"),
    ("foreign-key", "roar.interaction interaction_object_fkey → roar.object"),
    ("foreign-key", "roar.object_feature object_feature_object_fkey → roar.object"),
    ("view", "public.object_action (reads roar.action_object)"),
    # through roar.affordance, which answers every cell from the served model (migration 0010)
    ("view", "public.object_action (reads roar.affordance_model)"),
    ("view", "public.object_action (reads roar.affordance_column_factor)"),
    ("view", "public.object_action (reads roar.affordance_object_factor)"),
}
TRIGGERS_ON_DISTRIBUTED = 8  # per knowledge table: validate on insert and on update, two prediction guards,
# keep-on-request, three outbox ones
TRIGGERS_ON_REFERENCE = {"roar.action": 2, "roar.feature": 2, "roar.object": 1, "roar.predicate": 1,
                         "roar.category_parent": 2, "roar.role_category": 2}  # fmt: skip
TRIGGERS_ON_TAXONOMY = {"roar.object_category": 2}  # names cleaned, the relation tables' outbox (migration 0015);
# a reference table too (roar/db/citus.py PLAN says why)


def test_the_schema_under_the_documented_plan(db):
    with psycopg.connect(db.database_url) as conn:
        found = citus.findings(conn)
    unplaced = [f.where for f in found if f.rule == "unplaced"]
    assert not unplaced, f"place these tables in roar/db/citus.py PLAN and docs/scaling.md: {unplaced}"
    assert {(f.rule, f.where) for f in found if f.rule != "trigger"} == EXPECTED
    triggers: dict[str, int] = {}
    for f in found:
        if f.rule == "trigger":
            table = f.where.split()[0]
            triggers[table] = triggers.get(table, 0) + 1
    assert triggers == {**dict.fromkeys(KNOWLEDGE, TRIGGERS_ON_DISTRIBUTED), **TRIGGERS_ON_REFERENCE,
                        **TRIGGERS_ON_TAXONOMY}  # fmt: skip
    outbox = [f for f in found if f.where.endswith("_change_insert")]
    assert len(outbox) == 3 and all("once per shard" in f.detail and "NOTIFY" in f.detail for f in outbox)


MADE_UP = """
CREATE SCHEMA c;
CREATE TABLE c.ref (name text PRIMARY KEY);
CREATE TABLE c.loc (id int PRIMARY KEY);
CREATE TABLE c.good (object text NOT NULL REFERENCES c.ref (name), id bigint GENERATED ALWAYS AS IDENTITY,
                     PRIMARY KEY (object, id));
CREATE TABLE c.bad (id serial PRIMARY KEY, object text REFERENCES c.ref (name) ON UPDATE CASCADE,
                    other text REFERENCES c.ref (name) ON UPDATE CASCADE ON DELETE SET NULL,
                    loc int REFERENCES c.loc (id), UNIQUE (object, other));
CREATE UNIQUE INDEX bad_other ON c.bad (other);
CREATE TABLE c.follows (object text NOT NULL, gid bigint, FOREIGN KEY (object, gid) REFERENCES c.good (object, id));
CREATE TABLE c.crossed (object text NOT NULL, gid bigint, other text, UNIQUE (other, object),
                        FOREIGN KEY (other, gid) REFERENCES c.good (object, id));
CREATE TABLE c.registry (object text, gid bigint, FOREIGN KEY (object, gid) REFERENCES c.good (object, id));
CREATE TABLE c.pinned (name text REFERENCES c.loc2 (name) ON DELETE CASCADE);
CREATE FUNCTION c.touch() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN PERFORM pg_notify('x', ''); RETURN NEW; END $$;
CREATE TRIGGER on_bad BEFORE INSERT ON c.bad FOR EACH ROW EXECUTE FUNCTION c.touch();
CREATE TRIGGER on_ref BEFORE INSERT ON c.ref FOR EACH ROW EXECUTE FUNCTION c.touch();
CREATE TRIGGER on_loc BEFORE INSERT ON c.loc FOR EACH ROW EXECUTE FUNCTION c.touch();
"""
PLAN = {
    "c.ref": citus.REFERENCE,
    "c.registry": citus.REFERENCE,
    "c.pinned": citus.REFERENCE,
    "c.loc": citus.LOCAL,
    "c.loc2": citus.LOCAL,
    "c.good": citus.DISTRIBUTED_BY_OBJECT,
    "c.bad": citus.DISTRIBUTED_BY_OBJECT,
    "c.follows": citus.DISTRIBUTED_BY_OBJECT,
    "c.crossed": citus.DISTRIBUTED_BY_OBJECT,
}


@pytest.fixture
def made_up(empty_db):
    with psycopg.connect(empty_db.database_url, autocommit=True) as conn:
        conn.execute(MADE_UP.replace("CREATE TABLE c.pinned", "CREATE TABLE c.loc2 (name text PRIMARY KEY);\n"
                                     "CREATE TABLE c.pinned"))  # fmt: skip
        yield conn


def test_each_rule_fires_where_citus_refuses_and_only_there(made_up):
    found = {(f.rule, f.where): f.detail for f in citus.findings(made_up, PLAN, schemas=("c",))}
    assert set(found) == {
        ("not-null", "c.bad"),
        ("unique", "c.bad bad_pkey"),
        ("unique", "c.bad bad_other"),
            ("foreign-key", "c.bad bad_object_fkey → c.ref"),
        ("foreign-key", "c.bad bad_loc_fkey → c.loc"),
        ("trigger", "c.bad on_bad"),
        ("trigger", "c.ref on_ref"),
        ("foreign-key", "c.crossed crossed_other_gid_fkey → c.good"),
        ("foreign-key", "c.registry registry_object_gid_fkey → c.good"),
        ("foreign-key", "c.pinned pinned_name_fkey → c.loc2"),
        ("replica-identity", "c.follows"),
        ("replica-identity", "c.crossed"),
    }, found
    assert "ON UPDATE CASCADE" in found[("foreign-key", "c.bad bad_object_fkey → c.ref")]
    assert "coordinator-local" in found[("foreign-key", "c.bad bad_loc_fkey → c.loc")]
    assert "same position" in found[("foreign-key", "c.crossed crossed_other_gid_fkey → c.good")]
    assert (
        "reference table cannot reference a distributed"
        in found[("foreign-key", "c.registry registry_object_gid_fkey → c.good")]
    )
    assert "NOTIFY" in found[("trigger", "c.bad on_bad")] and "reference tables" in found[("trigger", "c.ref on_ref")]
    # not findings: a key with the distribution column, bigint identity, a cascade on another column (other →
    # c.ref ON UPDATE CASCADE), an FK between co-located tables on the distribution column, triggers on local tables


def test_a_table_missing_from_the_plan_is_named(made_up):
    found = citus.findings(made_up, {k: v for k, v in PLAN.items() if k != "c.good"}, schemas=("c",))
    assert (
        citus.Finding("unplaced", "c.good", "not in the Citus plan (roar/db/citus.py PLAN, docs/scaling.md)") in found
    )
