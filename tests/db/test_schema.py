"""Constraints and normalisation of the knowledge tables, as any client sees them."""

from __future__ import annotations

import psycopg
import pytest

from roar.db.connect import connect


@pytest.fixture
def client(db):
    with connect(db, "client", autocommit=True) as conn:
        yield conn


def insert_affordance(conn, action="cut", role=None, obj="cucumber", relation=True, confidence=0.9):
    conn.execute(
        "INSERT INTO roar.action_object (action, role, object, relation, confidence) VALUES (%s, %s, %s, %s, %s)",
        (action, role, obj, relation, confidence),
    )


def test_names_are_normalized_and_objects_registered(client):
    insert_affordance(client, action="  CUT ", role=" With", obj="Big   Knife ")
    row = client.execute("SELECT action, role, object FROM roar.action_object").fetchone()
    assert row == ("cut", "with", "big knife")
    assert client.execute("SELECT name FROM roar.object").fetchall() == [("big knife",)]


@pytest.mark.parametrize("confidence", [1.5, -0.1, float("nan")])
def test_confidence_outside_unit_interval_or_nan_is_rejected(client, confidence):
    with pytest.raises(psycopg.errors.CheckViolation, match=r"confidence must be a number in \[0, 1\]"):
        insert_affordance(client, confidence=confidence)


@pytest.mark.parametrize("column", ["action", "obj"])
def test_empty_names_are_rejected(client, column):
    with pytest.raises(psycopg.errors.CheckViolation, match="name must be non-empty"):
        insert_affordance(client, **{column: "   "})


def test_unknown_action_is_rejected_with_a_hint(client):
    with pytest.raises(psycopg.errors.ForeignKeyViolation, match='unknown action "fly"') as info:
        insert_affordance(client, action="fly")
    assert "INSERT INTO roar.action" in info.value.diag.message_hint


def test_undeclared_role_is_rejected(client):
    with pytest.raises(psycopg.errors.CheckViolation, match='action "cut" has no role "to"'):
        insert_affordance(client, role="to")


def test_unknown_source_is_rejected(client):
    with pytest.raises(psycopg.errors.CheckViolation, match='unknown source "rumour"'):
        client.execute(
            "INSERT INTO roar.action_object (action, object, relation, source) VALUES ('cut', 'apple', true, 'rumour')"
        )


def test_one_row_per_cell_and_source_but_sources_may_disagree(client):
    client.execute(
        "INSERT INTO roar.action_object (action, object, relation, confidence, source) VALUES "
        "('cut', 'apple', true, 0.9, 'observed'), ('cut', 'apple', false, 0.6, 'mined')"
    )
    with pytest.raises(psycopg.errors.UniqueViolation):
        insert_affordance(client, obj="apple")


def test_interaction_effect_must_be_declared_and_arity_respected(client):
    client.execute(
        "INSERT INTO roar.interaction (action, object, other_object, effect) "
        "VALUES ('stack', 'cup', 'ball', 'Inserted-In')"
    )
    assert client.execute("SELECT effect FROM roar.interaction").fetchone() == ("inserted-in",)
    with pytest.raises(psycopg.errors.CheckViolation, match='effect "flew" is not declared'):
        client.execute(
            "INSERT INTO roar.interaction (action, object, other_object, effect) VALUES ('stack', 'cup', 'box', 'flew')"
        )
    with pytest.raises(psycopg.errors.CheckViolation, match="other_object is required"):
        client.execute("INSERT INTO roar.interaction (action, object) VALUES ('stack', 'cup')")
    with pytest.raises(psycopg.errors.CheckViolation, match="other_object must be NULL"):
        client.execute("INSERT INTO roar.interaction (action, object, other_object) VALUES ('top-poke', 'cup', 'box')")


def test_feature_kinds_and_finite_values(client):
    client.execute(
        "INSERT INTO roar.object_feature (object, feature, relation, confidence) VALUES ('cucumber', 'soft', true, 0.9)"
    )
    client.execute("INSERT INTO roar.object_feature (object, feature, value) VALUES ('cucumber', 'height', 0.2)")
    kinds = dict(client.execute("SELECT name, kind FROM roar.feature").fetchall())
    assert kinds == {"soft": "boolean", "height": "numeric"}
    with pytest.raises(psycopg.errors.CheckViolation, match='feature "soft" is boolean'):
        client.execute("INSERT INTO roar.object_feature (object, feature, value) VALUES ('banana', 'soft', 1)")
    with pytest.raises(psycopg.errors.CheckViolation, match="finite number"):
        client.execute(
            "INSERT INTO roar.object_feature (object, feature, value) VALUES ('banana', 'height', 'Infinity')"
        )


def test_affordance_view_consolidates_observations_then_predictions(client):
    client.execute(
        "INSERT INTO roar.action_object (action, role, object, relation, confidence, source) VALUES "
        "('cut', NULL, 'apple', true, 0.9, 'observed'), "
        "('cut', NULL, 'apple', false, 0.7, 'mined'), "
        "('cut', NULL, 'stone', NULL, NULL, 'observed')"
    )
    rows = {
        r[0]: r[1:]
        for r in client.execute(
            "SELECT object, relation, round(p_true::numeric, 3)::float8, provenance, source, n_observations "
            "FROM roar.affordance"
        )
    }
    # votes: P(true) = 0.9 and 1 - 0.7 = 0.3, averaged: 0.6
    assert rows["apple"] == (True, pytest.approx(0.6), "observed", "mixed", 2)
    assert rows["stone"] == (None, None, "missing", None, 0)


def test_object_action_view_takes_the_seed_reports_inserts(client):
    client.execute(
        "INSERT INTO object_action (object, action, preposition, score) VALUES ('bowl_blue', 'pour', 'to', 1.0)"
    )
    client.execute("INSERT INTO object_action VALUES ('rock', 'cut', NULL, 0.2)")
    stored = client.execute(
        "SELECT object, relation, confidence, source FROM roar.action_object ORDER BY object"
    ).fetchall()
    assert stored == [
        ("bowl_blue", True, 1.0, "observed"),
        ("rock", False, pytest.approx(0.8), "observed"),
    ]
    score = client.execute("SELECT score FROM object_action WHERE object = 'rock'").fetchone()[0]
    assert score == pytest.approx(0.2)
    with pytest.raises(psycopg.errors.CheckViolation, match=r"score must be a number in \[0, 1\]"):
        client.execute("INSERT INTO object_action VALUES ('rock', 'cut', NULL, 2)")


@pytest.mark.parametrize("raw", ["kiwi\t", "\tkiwi", "kiwi\u00a0", " Kiwi \n", "kiwi"])
def test_a_name_with_any_surrounding_whitespace_cleans_to_itself_once_cleaned(client, raw):
    """Migration 0012: tabs and no-break spaces at either end are trimmed like spaces (a second cleaning changed
    'kiwi ' again, and writes failed on a raw foreign-key error)."""
    once = client.execute("SELECT roar.clean_name(%s)", (raw,)).fetchone()[0]
    assert once == "kiwi" and client.execute("SELECT roar.clean_name(%s)", (once,)).fetchone()[0] == once
    client.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', %s, true)", (raw,))
    assert client.execute("SELECT object FROM roar.action_object").fetchall() == [("kiwi",)]


def test_no_view_uses_pgvector_whose_build_crashes_some_cpus(client):
    """The wheel's pgvector killed a backend with SIGILL on a CPU without AVX-512 (migration 0013)."""
    assert client.execute("SELECT count(*) FROM pg_extension WHERE extname = 'vector'").fetchone() == (0,)
    (definition,) = client.execute("SELECT pg_get_viewdef('roar.affordance_served'::regclass)").fetchone()
    assert "unnest(o.factor, c.factor)" in definition.lower() and "vector" not in definition


@pytest.mark.parametrize(
    ("raw", "clean"),
    [
        ("ＣＵＴ", "cut"),  # fullwidth letters (NFKC)
        ("cafe\u0301", "café"),  # NFD: the same object as NFC café
        ("caf\u00e9", "café"),
        ("ﬁle", "file"),  # a ligature
        ("kn\u200bife", "knife"),  # an invisible character inside a name
        ("\ufeffknife\u2060", "knife"),
        ("big\u3000knife", "big knife"),  # ideographic space: a space
        ("big\u0085knife", "big knife"),  # NEL is a line break: a space
        ("e\u200b\u0301", "é"),  # what removing the invisible joins is normalised too: cleaning is idempotent
    ],
)
def test_names_are_nfkc_normalized_once(client, raw, clean):
    """Issue 23: café in NFC and NFD were two objects, fullwidth ＣＵＴ was stored as ｃｕｔ."""
    once = client.execute("SELECT roar.clean_name(%s)", (raw,)).fetchone()[0]
    assert once == clean and client.execute("SELECT roar.clean_name(%s)", (once,)).fetchone()[0] == once


@pytest.mark.parametrize("raw", ["\u200b", "\ufeff", "\u0085", " \u200b\u200d ", "\u2060\u00ad", "\u3164", "\x01"])
def test_a_name_of_invisible_characters_only_is_refused(client, raw):
    """Issue 23: U+200B, U+FEFF and U+0085 were accepted as object names."""
    assert client.execute("SELECT roar.clean_name(%s)", (raw,)).fetchone() == (None,)
    with pytest.raises(psycopg.errors.CheckViolation, match="object name must be non-empty"):
        insert_affordance(client, obj=raw)
    with pytest.raises(psycopg.errors.CheckViolation, match=r"batch refused.*object name must be non-empty"):
        client.execute("SELECT roar.merge_action_object(ARRAY['cut'], ARRAY[NULL], ARRAY[%s], ARRAY[true], "
                       "ARRAY[NULL::real], ARRAY['observed'])", (raw,))  # fmt: skip
    assert client.execute("SELECT count(*) FROM roar.object").fetchone() == (0,)


def test_cleaning_is_idempotent_on_any_text(client):
    """A property over random Unicode text (hypothesis), checked in one query: clean(clean(x)) = clean(x)."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    texts = st.text(st.characters(blacklist_categories=["Cs"], blacklist_characters="\x00"), max_size=12)

    @given(st.lists(texts, min_size=1, max_size=50))
    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
    def check(names: list[str]) -> None:
        unstable = client.execute(
            "SELECT n, c, roar.clean_name(c) FROM (SELECT n, roar.clean_name(n) AS c FROM unnest(%s::text[]) n) t "
            "WHERE roar.clean_name(c) IS DISTINCT FROM c",
            (names,),
        ).fetchall()
        assert unstable == []

    check()


def test_a_feature_keeps_its_kind_while_observations_use_it(client, db):
    """Issue 23: `UPDATE roar.feature SET kind` was accepted under boolean rows; the next refit dropped them."""
    client.execute("INSERT INTO roar.object_feature (object, feature, relation) VALUES ('cucumber', 'soft', true)")
    with pytest.raises(psycopg.errors.ForeignKeyViolation, match='feature "soft" keeps kind boolean') as info:
        client.execute("UPDATE roar.feature SET kind = 'numeric' WHERE name = 'soft'")
    assert "delete" in info.value.diag.message_hint
    assert client.execute("SELECT kind FROM roar.feature WHERE name = 'soft'").fetchone() == ("boolean",)
    client.execute("UPDATE roar.feature SET description = 'gives way' WHERE name = 'soft'")  # other columns: fine
    # only predictions (and requests) of the old kind: the change is allowed, and the predictions go with it
    client.execute("INSERT INTO roar.feature (name, kind) VALUES ('height', 'numeric')")
    with connect(db, "learner") as learner:
        run = learner.execute("INSERT INTO roar.model_run (table_name, learner) VALUES ('roar.object_feature', "
                              "'test') RETURNING id").fetchone()[0]  # fmt: skip
        learner.execute("INSERT INTO roar.object_feature (object, feature, value, confidence, source, model_run) "
                        "VALUES ('apple', 'height', 0.1, 0.7, 'predicted', %s)", (run,))  # fmt: skip
        learner.commit()
    client.execute("INSERT INTO roar.object_feature (object, feature) VALUES ('banana', 'height')")  # a request
    client.execute("UPDATE roar.feature SET kind = 'boolean' WHERE name = 'height'")
    rows = client.execute("SELECT object, relation, value, source FROM roar.object_feature WHERE feature = 'height'")
    assert rows.fetchall() == [("banana", None, None, "observed")]
