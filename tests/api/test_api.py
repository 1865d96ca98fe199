"""Every endpoint over real HTTP, against a real database."""

from __future__ import annotations

import json

import httpx
import pytest

from roar.api.serve import serving
from roar.db.connect import connect
from roar.db.importer import import_file
from roar.db.seed import DATA_DIR, load_seed_knowledge
from tests.api.conftest import insert_predictions


def seed(settings) -> None:
    with connect(settings, "client") as conn:
        load_seed_knowledge(conn)


def table_3_1(settings) -> None:
    """Only the seed's Table 3.1 (the web-mined sample adds noise such as cucumber stir-in)."""
    with connect(settings, "client") as conn:
        import_file(conn, DATA_DIR / "table_3_1.tsv", "action_object", "planner")


def count(settings, table: str) -> int:
    with connect(settings, "client") as conn:
        return conn.execute(f"SELECT count(*) FROM roar.{table}").fetchone()[0]


def test_health_reports_database_migrations_and_freshness(api):
    seed(api.settings)
    with api.client() as http:
        answer = http.get("/v1/health")
    assert answer.status_code == 200
    body = answer.json()
    assert body["database"] == "ok" and body["migrations"] == "current"
    assert {"roar.action_object", "roar.interaction"} <= {t["table_name"] for t in body["freshness"]}
    pending = {t["table_name"]: t["pending_changes"] for t in body["freshness"]}
    assert pending["roar.action_object"] > 0  # the seed is in, no worker has run


def test_objects_list_and_detail_with_provenance(api):
    seed(api.settings)
    with api.client() as http:
        page = http.get("/v1/objects", params={"limit": 500}).json()
        banana = http.get("/v1/objects/Banana ").json()
        missing = http.get("/v1/objects/unicorn")
    assert "banana" in {o["name"] for o in page["objects"]} and page["total"] >= len(page["objects"])
    cells = {(a["action"], a["role"]): a for a in banana["affordances"]}
    assert cells[("cut", None)]["provenance"] == "observed"
    assert (
        cells[("cut", None)]["p_true"] == 1.0 and cells[("cut", None)]["source"] == "planner"
    )  # Table 3.1 comes from the planner
    assert missing.status_code == 404 and "unknown object 'unicorn'" in missing.json()["detail"]


def test_affordances_and_interactions_filters(api):
    seed(api.settings)
    with connect(api.settings, "client") as conn:
        conn.execute(
            "INSERT INTO roar.interaction (action, object, other_object, effect) VALUES ('stack', 'bowl', 'banana', "
            "'inserted-in')"
        )
        conn.commit()
    with api.client() as http:
        cut_with = http.get("/v1/affordances", params={"action": "cut", "role": "with"}).json()
        stacks = http.get("/v1/interactions", params={"action": "stack", "object": "bowl"}).json()
        assert http.get("/v1/affordances", params={"action": "juggle"}).status_code == 404
        assert http.get("/v1/interactions", params={"object": "unicorn"}).status_code == 404
        assert http.get("/v1/affordances", params={"limit": 100000}).status_code == 422
        cut_alone = http.get("/v1/affordances", params={"action": "cut", "no_role": "true"}).json()
        assert http.get("/v1/affordances", params={"role": "with", "no_role": "true"}).status_code == 422
    assert {"knife", "cleaver"} <= {a["object"] for a in cut_with}
    assert cut_alone and all(a["role"] is None and a["action"] == "cut" for a in cut_alone)
    assert stacks == [
        {"action": "stack", "object": "bowl", "other_object": "banana", "effect": "inserted-in", "confidence": None,
         "provenance": "observed", "source": "observed", "model_run": None, "details": None}
    ]  # fmt: skip


def test_cucumber_is_replaced_by_banana_and_knife_by_cleaver(api):
    table_3_1(api.settings)
    with api.client() as http:
        answer = http.post(
            "/v1/replacements", json={"missing": "cucumber", "candidates": ["banana", "knife", "board", "bowl"]}
        ).json()
        tool = http.post(
            "/v1/replacements",
            json={"missing": "knife", "required": [{"action": "cut", "role": "with"}],
                  "candidates": ["banana", "cleaver", "board"]},
        ).json()  # fmt: skip
    assert [r["object"] for r in answer["replacements"]] == ["banana"]
    assert {(r["action"], r["role"]) for r in answer["required"]} == {("cut", None), ("drop", None),
                                                                        ("pick place", None)}  # fmt: skip
    evidence = answer["replacements"][0]["evidence"]
    assert all(e["provenance"] == "observed" and e["p_true"] == 1.0 for e in evidence)
    assert [r["object"] for r in tool["replacements"]] == ["cleaver"]


def test_nothing_qualifies_gives_an_empty_list_and_a_reason(api):
    seed(api.settings)
    with api.client() as http:
        answer = http.post("/v1/replacements", json={"missing": "cucumber", "candidates": ["board", "hand"]}).json()
    assert answer["replacements"] == []
    assert "no candidate affords all of" in answer["reason"]
    assert answer["unknown_candidates"] == ["hand"]


def test_ranking_uses_predictions_when_observations_are_missing(api):
    table_3_1(api.settings)
    run = insert_predictions(api.settings, "courgette", {"cut": 0.9, "drop": 0.8, "pick place": 0.95})
    insert_predictions(api.settings, "carrot", {"cut": 0.6})
    with api.client() as http:
        answer = http.post(
            "/v1/replacements",
            json={"missing": "cucumber", "candidates": ["courgette", "banana", "carrot"], "min_confidence": 0.5},
        ).json()
    ranked = [(r["object"], round(r["probability"], 3)) for r in answer["replacements"]]
    assert ranked == [("banana", 1.0), ("courgette", round(0.9 * 0.8 * 0.95, 3))]
    courgette = answer["replacements"][1]["evidence"]
    assert {e["provenance"] for e in courgette} == {"predicted"} and all(e["model_run"] == run for e in courgette)


def test_unknown_names_in_a_replacement_query(api):
    seed(api.settings)
    with api.client() as http:
        assert http.post("/v1/replacements", json={"missing": "unicorn"}).status_code == 404
        bad_action = http.post("/v1/replacements", json={"missing": "x", "required": [{"action": "juggle"}]})
        bad_role = http.post("/v1/replacements", json={"missing": "x", "required": [{"action": "cut", "role": "over"}]})
    assert bad_action.status_code == 404 and "unknown action 'juggle'" in bad_action.json()["detail"]
    assert bad_role.status_code == 422 and "has no role 'over'" in bad_role.json()["detail"]


def test_posting_observations_writes_them_and_they_are_observations(api):
    body = {
        "observations": [
            {"kind": "action_object", "action": "cut", "role": None, "object": "banana", "relation": True,
             "confidence": 0.9, "source": "observed"},
            {"kind": "action_object", "action": "cut", "object": "mango", "relation": None},
            {"kind": "interaction", "action": "stack", "object": "bowl", "other_object": "banana",
             "effect": "inserted-in"},
            {"kind": "object_feature", "object": "banana", "feature": "length_cm", "value": 18.5},
        ]
    }  # fmt: skip
    with api.client(api.key) as http:
        answer = http.post("/v1/observations", json=body)
    assert answer.status_code == 201, answer.text
    assert answer.json()["written"] == {"roar.action_object": 2, "roar.interaction": 1, "roar.object_feature": 1}
    with connect(api.settings, "client") as conn:
        assert conn.execute(
            "SELECT relation, confidence, source FROM roar.action_object WHERE object = 'banana'"
        ).fetchall() == [(True, pytest.approx(0.9), "observed")]
        assert conn.execute("SELECT relation FROM roar.action_object WHERE object = 'mango'").fetchone() == (None,)


@pytest.mark.parametrize(
    ("row", "field"),
    [
        ({"kind": "action_object", "action": "cut", "object": "x", "relation": True, "confidence": 1.5}, "confidence"),
        ({"kind": "action_object", "action": "cut", "object": "x", "relation": True, "source": "predicted"}, "source"),
        ({"kind": "action_object", "action": "cut", "object": "", "relation": True}, "object"),
        ({"kind": "action_object", "action": "cut", "object": "x", "relation": True, "colour": "red"}, "colour"),
        ({"kind": "teleport", "object": "x"}, "kind"),
    ],
)
def test_an_invalid_row_is_a_422_naming_the_field_and_nothing_is_written(api, row, field):
    good = {"kind": "action_object", "action": "cut", "object": "banana", "relation": True}
    with api.client(api.key) as http:
        answer = http.post("/v1/observations", json={"observations": [good, row]})
    assert answer.status_code == 422
    locations = [e["loc"] for e in answer.json()["detail"]]
    assert any(loc[:3] == ["body", "observations", 1] and (field in loc or field == "kind") for loc in locations)
    assert count(api.settings, "action_object") == 0


def test_rows_the_database_rejects_are_reported_by_row_and_nothing_is_written(api):
    body = {"observations": [
        {"kind": "action_object", "action": "cut", "object": "banana", "relation": True},
        {"kind": "interaction", "action": "stack", "object": "bowl", "effect": "inserted-in"},
        {"kind": "action_object", "action": "juggle", "object": "banana", "relation": True},
        {"kind": "interaction", "action": "stack", "object": "bowl", "other_object": "cup", "effect": "exploded"},
    ]}  # fmt: skip
    with api.client(api.key) as http:
        answer = http.post("/v1/observations", json=body)
    assert answer.status_code == 422
    errors = answer.json()["errors"]
    assert any(e["row"] == 2 and "unknown action 'juggle'" in e["message"] for e in errors), errors
    assert any(e["row"] == 1 and "other_object is required" in e["message"] for e in errors), errors
    assert any(e["row"] == 3 and "effect 'exploded' is not declared" in e["message"] for e in errors), errors
    assert count(api.settings, "action_object") == 0 and count(api.settings, "interaction") == 0


def test_invisible_and_confusable_names_are_one_name_or_none_through_the_api(api):
    """Issue 23: the API's spellings are the database's (roar.clean_name): NFKC, no invisible characters."""
    body = {"observations": [
        {"kind": "action_object", "action": "ＣＵＴ", "object": "cafe\u0301", "relation": True},
        {"kind": "action_object", "action": "cut", "object": "caf\u00e9", "relation": True, "source": "mined"},
    ]}  # fmt: skip
    with api.client(api.key) as http:
        assert http.post("/v1/observations", json=body).status_code == 201
        invisible = http.post("/v1/observations", json={"observations": [
            {"kind": "action_object", "action": "cut", "object": "\u200b\ufeff", "relation": True}]})  # fmt: skip
        asked = http.post("/v1/replacements", json={"missing": "CAFE\u0301", "required": [{"action": "ｃｕｔ"}]})
        blank = http.post("/v1/replacements", json={"missing": "\u2060", "required": [{"action": "cut"}]})
    assert invisible.status_code == 422
    assert "object name must be non-empty" in invisible.json()["errors"][0]["message"]
    assert asked.status_code == 200 and asked.json()["missing"] == "caf\u00e9"
    assert asked.json()["required"] == [{"action": "cut", "role": None}]
    assert blank.status_code == 422 and "blank once cleaned" in blank.json()["detail"]
    with connect(api.settings, "client") as conn:
        assert conn.execute("SELECT DISTINCT object FROM roar.action_object").fetchall() == [("caf\u00e9",)]


def test_the_same_cell_twice_in_one_request_is_reported_and_nothing_is_written(api):
    row = {"kind": "action_object", "action": "cut", "role": "with", "object": "knife", "relation": True}
    other = {"kind": "object_feature", "object": "knife", "feature": "sharp", "relation": True}
    body = {"observations": [other, row, {**row, "object": "Knife ", "relation": False}]}
    with api.client(api.key) as http:
        answer = http.post("/v1/observations", json=body)
    assert answer.status_code == 422
    assert answer.json()["errors"] == [{"row": 2, "message": "same cell as row 1"}]
    assert count(api.settings, "action_object") == 0 and count(api.settings, "object_feature") == 0


def test_writes_need_a_valid_key(api):
    body = {"observations": [{"kind": "action_object", "action": "cut", "object": "banana", "relation": True}]}
    with api.client() as http:
        assert http.post("/v1/observations", json=body).status_code == 401
    with api.client("roar_000000000000_" + "x" * 43) as http:
        assert http.post("/v1/observations", json=body).status_code == 403
    with api.client(api.key[:-1] + ("A" if api.key[-1] != "A" else "B")) as http:
        assert http.post("/v1/observations", json=body).status_code == 403
    with api.client("not a key") as http:
        assert http.post("/v1/observations", json=body).status_code == 403
    assert count(api.settings, "action_object") == 0


def test_oversized_and_malformed_bodies_are_rejected(api):
    with api.client(api.key) as http:
        huge = http.post(
            "/v1/observations", content=b'{"observations": [' + b" " * (17 * 2**20) + b"]}",
            headers={"Content-Type": "application/json"},
        )  # fmt: skip
        assert huge.status_code == 413
        broken = http.post(
            "/v1/observations", content=b'{"observations": [', headers={"Content-Type": "application/json"}
        )
        assert broken.status_code == 422
        empty = http.post("/v1/observations", json={"observations": []})
        assert empty.status_code == 422
    assert count(api.settings, "action_object") == 0


def test_sql_injection_strings_are_just_names(api):
    seed(api.settings)
    evil = "banana'; DROP TABLE roar.action_object; --"
    with api.client(api.key) as http:
        assert http.get(f"/v1/objects/{evil}").status_code == 404
        assert http.get("/v1/affordances", params={"object": evil}).status_code == 404
        answer = http.post("/v1/replacements", json={"missing": "cucumber", "candidates": [evil, "banana"]}).json()
        assert answer["unknown_candidates"] == [evil.lower()]
        written = http.post("/v1/observations", json={"observations": [
            {"kind": "action_object", "action": "cut", "object": evil, "relation": True}]})  # fmt: skip
        assert written.status_code == 201
        assert http.get(f"/v1/objects/{evil}").json()["name"] == evil.lower()
    assert count(api.settings, "action_object") > 10  # the table is still there


def test_suggestions_and_models(api):
    with connect(api.settings, "learner") as conn:
        run = conn.execute(
            "INSERT INTO roar.model_run (table_name, learner, status, metrics) VALUES ('roar.interaction', "
            "'KnowledgePropagation', 'finished', '{\"cv_accuracy\": 0.9}') RETURNING id"
        ).fetchone()[0]
        conn.execute(
            "INSERT INTO roar.suggestion_entry (table_name, model_run, rank, cell, predicted, confidence) "
            "VALUES ('roar.interaction', %s, 1, %s, '\"piled-up\"', 0.4)",
            (run, json.dumps({"action": "stack", "object": "cup", "other_object": "ball"})),
        )
        conn.execute("UPDATE roar.refit_job SET last_run = %s WHERE table_name = 'roar.interaction'", (run,))
        conn.commit()
    with api.client() as http:
        suggestions = http.get("/v1/suggestions", params={"table": "interaction", "n": 5}).json()
        models = http.get("/v1/models").json()
    assert suggestions[0]["cell"]["other_object"] == "ball" and suggestions[0]["predicted"] == "piled-up"
    assert models[0]["learner"] == "KnowledgePropagation" and models[0]["metrics"]["cv_accuracy"] == 0.9


def test_reads_can_require_a_key(db):
    settings = db.model_copy(update={"api_read_key_required": True})
    with serving(settings) as url:
        assert httpx.get(f"{url}/v1/objects").status_code == 401


def test_a_database_outage_is_a_503_not_a_stack_trace(db):
    broken = db.model_copy(update={"database_url": "postgresql://postgres@/nowhere?host=/nonexistent&connect_timeout=1",
                                   "client_url": None})  # fmt: skip
    with serving(broken) as url:
        answer = httpx.get(f"{url}/v1/health", timeout=30)
        assert answer.status_code == 503
        assert answer.json() == {"detail": "the database is unavailable; try again shortly"}


def test_replacements_see_a_write_committed_after_a_cached_answer(api):
    """The per-process knowledge cache never serves an answer older than the last commit."""
    table_3_1(api.settings)
    query = {"missing": "cucumber", "required": [{"action": "cut"}], "candidates": ["banana", "melon"]}
    with api.client(api.key) as http:
        first = http.post("/v1/replacements", json=query).json()
        assert [r["object"] for r in first["replacements"]] == ["banana"]
        with connect(api.settings, "client") as conn:
            conn.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'melon', true)")
            conn.execute("UPDATE roar.action_object SET relation = false WHERE object = 'banana' AND action = 'cut'")
            conn.commit()
        second = http.post("/v1/replacements", json=query).json()
    assert [r["object"] for r in second["replacements"]] == ["melon"]


def test_replacements_see_a_write_that_commits_after_a_later_one(api):
    """A transaction that took its outbox ids before another one and commits after it is still seen."""
    table_3_1(api.settings)
    query = {"missing": "cucumber", "required": [{"action": "cut"}], "candidates": ["banana", "melon"]}
    with api.client(api.key) as http, connect(api.settings, "client") as early, connect(api.settings, "client") as late:
        early.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'melon', true)")
        early.execute("UPDATE roar.action_object SET relation = false WHERE object = 'banana' AND action = 'cut'")
        late.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('drop', 'plate', true)")
        late.commit()  # the newest outbox id is now past the open transaction's ids
        first = http.post("/v1/replacements", json=query).json()
        assert [r["object"] for r in first["replacements"]] == ["banana"]
        early.commit()
        second = http.post("/v1/replacements", json=query).json()
    assert [r["object"] for r in second["replacements"]] == ["melon"]


def test_a_correction_in_sql_is_what_the_api_answers_next(api):
    """issue 12: `UPDATE ... SET relation = false` on a prediction must stop the object being offered."""
    table_3_1(api.settings)
    insert_predictions(api.settings, "zucchini", {"cut": 0.5, "drop": 0.95, "pick place": 0.95})
    query = {"missing": "cucumber", "candidates": ["zucchini"], "min_confidence": 0.4}
    with api.client() as http:
        assert [r["object"] for r in http.post("/v1/replacements", json=query).json()["replacements"]] == ["zucchini"]
        with connect(api.settings, "client", autocommit=True) as conn:
            conn.execute(
                "UPDATE roar.action_object SET relation = false "
                "WHERE action = 'cut' AND role IS NULL AND object = 'zucchini' AND source = 'predicted'"
            )
        assert http.post("/v1/replacements", json=query).json()["replacements"] == []
        cut = http.get("/v1/affordances", params={"object": "zucchini", "action": "cut"}).json()
    assert [(a["relation"], a["p_true"], a["provenance"]) for a in cut] == [(False, 0.0, "observed")]


def test_the_problems_the_database_finds_are_listed_up_to_twenty_and_counted(api):
    body = {"observations": [{"kind": "action_object", "action": "juggle", "object": f"o{i}", "relation": True}
                             for i in range(500)]}  # fmt: skip
    with api.client(api.key) as http:
        answer = http.post("/v1/observations", json=body)
    assert answer.status_code == 422
    assert len(answer.json()["errors"]) == 20 and answer.json()["error_count"] == 500
    assert count(api.settings, "action_object") == 0


@pytest.mark.parametrize("route", ["/v1/observations", "/v1/replacements", "/v1/categories"])
def test_a_body_nested_600_deep_is_a_4xx_not_a_500(api, route):
    nested = "[" * 600 + "]" * 600
    with api.client(api.key) as http:
        answer = http.post(route, content=f'{{"x": {nested}}}', headers={"content-type": "application/json"})
    assert 400 <= answer.status_code < 500, answer.text[:300]
    assert len(answer.content) < 100_000


def test_an_outage_of_a_stopped_embedded_server_tells_the_operator_how_to_start_it(tmp_path, db):
    """A new user stopped the database under `roar api`: its log repeated connection errors, never the way out."""
    from roar.api.app import _operator_hint
    from roar.settings import Settings

    stopped = Settings(database_url=None, data_dir=tmp_path)  # ROAR's own server, not running there
    assert _operator_hint(stopped) == "; the embedded PostgreSQL is not running: `roar db start`"
    assert _operator_hint(db) == ""  # a server of the user's own (ROAR_DATABASE_URL): not ROAR's to start
