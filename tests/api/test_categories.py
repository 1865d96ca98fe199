"""The taxonomy over REST: an object's categories and those above them; is-a facts written with a key."""

from __future__ import annotations

from roar.db.connect import connect
from roar.seeding import load_shipped_knowledge


def test_an_objects_categories_nearest_first_with_their_provenance(api):
    with connect(api.settings, "client") as conn:
        load_shipped_knowledge(conn)
    with api.client() as client:
        answer = client.get("/v1/objects/zucchini/categories")
        missing = client.get("/v1/objects/nosuchthing/categories")
    assert answer.status_code == 200
    rows = answer.json()
    assert rows[0] == {"category": "zucchini.n.02", "depth": 0, "source": "wordnet", "sense": "zucchini.n.02",
                       "note": "kitchen context: sense 2 of 2"}  # fmt: skip
    assert {"category": "vegetable.n.01", "depth": 3, "source": None, "sense": None, "note": None} in rows
    assert [r["depth"] for r in rows] == sorted(r["depth"] for r in rows)
    assert missing.status_code == 404


def test_is_a_facts_are_written_with_a_key_and_teach_the_relation_tables(api):
    body = {
        "facts": [
            {"object": "Courgette ", "category": "vegetable.n.01"},
            {"object": "cleaver", "category": "tool"},
        ]
    }
    with api.client() as anonymous:
        assert anonymous.post("/v1/categories", json=body).status_code == 401
    with api.client(api.key) as client:
        written = client.post("/v1/categories", json=body)
        again = client.post("/v1/categories", json=body)
        courgette = client.get("/v1/objects/courgette/categories").json()
    assert written.status_code == 201 and written.json() == {"written": {"object_category": 2}}
    assert again.json() == {"written": {"object_category": 0}}  # known facts are not written twice
    assert [r["category"] for r in courgette] == ["vegetable.n.01"]
    with connect(api.settings, "client") as conn:
        pending = dict(conn.execute("SELECT table_name, count(*) FROM roar.change WHERE processed_run IS NULL "
                                    "GROUP BY 1").fetchall())  # fmt: skip
    assert pending.get("roar.action_object", 0) >= 1 and pending.get("roar.interaction", 0) >= 1


def test_a_fact_the_database_refuses_is_a_422_that_writes_nothing(api):
    bad = {"facts": [{"object": "pear", "category": "fruit"}, {"object": "pear", "category": "pear"}]}
    too_many = {"facts": [{"object": f"o{i}", "category": "c"} for i in range(1001)]}
    with api.client(api.key) as client:
        answer = client.post("/v1/categories", json=bad)
        pear = client.get("/v1/objects/pear/categories")
        oversized = client.post("/v1/categories", json=too_many)
    assert answer.status_code == 422
    assert answer.json()["detail"] == "fact 2 (pear is-a pear): an object cannot be its own category"
    assert pear.status_code == 404  # not even the first fact, nor the object
    assert oversized.status_code == 422
    with api.client(api.key) as client:
        tab = client.post("/v1/categories", json={"facts": [{"object": "pear", "category": "soft\tfruit"}]})
    assert tab.status_code == 422, tab.text
    assert tab.json()["detail"][0]["msg"].endswith("must not contain control characters (found '\\t' at 5)")


def test_an_objects_categories_are_paged_like_every_list(api):
    with connect(api.settings, "client") as conn:
        load_shipped_knowledge(conn)
    with api.client() as client:
        every = client.get("/v1/objects/zucchini/categories").json()
        first = client.get("/v1/objects/zucchini/categories?limit=3").json()
        rest = client.get("/v1/objects/zucchini/categories?limit=1000&offset=3").json()
        too_many = client.get(f"/v1/objects/zucchini/categories?limit={api.settings.api_page_limit + 1}")
    assert len(every) > 3 and first == every[:3] and rest == every[3:]
    assert too_many.status_code == 422
