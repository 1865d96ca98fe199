"""Datasets: reproducible, order-independent, stored in ROAR without duplicates; perception features."""

import csv

import numpy as np
import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.db.connect import connect
from roar.sim import dataset, perception, world
from roar.sim.actions import ACTIONS, COLUMNS
from roar.sim.objects import BY_NAME, select

SUBSET = "box-small,ball-large,cup-large,tube-large,tall-block-large"
runner = CliRunner()


def test_same_seed_same_dataset_whatever_the_number_of_workers():
    tasks = dataset.plan_tasks(select(SUBSET), ["front-poke", "stack"])
    one = [i.row() for i in dataset.simulate(tasks, seed=7, workers=1)]
    two = [i.row() for i in dataset.simulate(tasks, seed=7, workers=2)]
    assert one == two
    assert len(one) == 5 + 5 * 4


def test_a_different_seed_changes_the_aim_errors():
    tasks = dataset.plan_tasks(select("box-small,cup-large"), ["stack"])
    a = [i.details for i in dataset.simulate(tasks, seed=1)]
    b = [i.details for i in dataset.simulate(tasks, seed=2)]
    assert a != b


def test_csv_output_starts_with_the_cell_columns(tmp_path):
    path = tmp_path / "out.csv"
    result = runner.invoke(
        app, ["sim", "run", "--objects", "box-small,cup-large", "--out", str(path), "--workers", "1"]
    )
    assert result.exit_code == 0, result.output
    with path.open() as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0])[:4] == ["action", "object", "other_object", "effect"]
    assert list(rows[0]) == list(COLUMNS)
    assert len(rows) == 4 * 2 + 2  # four single actions on each object, stack on both ordered pairs
    assert {r["action"] for r in rows} == set(ACTIONS)
    inserted = [r for r in rows if r["action"] == "stack" and r["object"] == "cup-large"]
    assert inserted[0]["other_object"] == "box-small" and inserted[0]["effect"] == "inserted-in"


def sim_interactions(conn) -> list[tuple]:
    return conn.execute(
        "SELECT action, object, other_object, effect, details FROM roar.interaction WHERE source = 'sim' "
        "ORDER BY 1, 2, 3"
    ).fetchall()


def test_run_writes_interactions_and_features_into_roar_idempotently(db, env_for):
    env_for(db)
    args = ["sim", "run", "--objects", "box-small,ball-large,cup-large", "--workers", "1", "--seed", "3"]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    with connect(db, "client") as conn:
        rows = sim_interactions(conn)
        features = conn.execute(
            "SELECT count(*), count(DISTINCT object) FROM roar.object_feature WHERE source = 'sim'"
        ).fetchone()
        changes = conn.execute("SELECT count(*) FROM roar.change").fetchone()[0]
    assert len(rows) == 4 * 3 + 6
    assert features == (3 * len(perception.feature_names()), 3)
    stack = {(r[1], r[2]): r[3] for r in rows if r[0] == "stack"}
    assert stack[("cup-large", "box-small")] == "inserted-in"
    assert stack[("ball-large", "box-small")] == "tumbled-over"
    assert "dx" in rows[0][4]  # continuous effects kept in details
    second = runner.invoke(app, args)
    assert second.exit_code == 0, second.output
    with connect(db, "client") as conn:
        again = sim_interactions(conn)
        assert conn.execute("SELECT count(*) FROM roar.change").fetchone()[0] == changes  # nothing changed
    assert again == rows


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["sim", "run", "--objects", "box-small,teapot"], "unknown object(s): teapot"),
        (["sim", "run", "--objects", "box-small", "--actions", "juggle"], "unknown action(s): juggle"),
        (["sim", "run", "--objects", ","], "no objects given"),
        (["sim", "explore", "--budget", "0", "--objects", SUBSET, "--no-store"], "--budget must be at least 1"),
        (["sim", "explore", "--action", "top-poke", "--no-store"], "paired action"),
        (["sim", "explore", "--strategy", "lucky", "--no-store"], "unknown strategy"),
        (["sim", "render", "--action", "stack", "--objects", "box-small"], "exactly two objects"),
    ],
)
def test_bad_arguments_give_a_clear_error(args, message, db, env_for):
    env_for(db)
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert message in " ".join(result.output.split())
    with connect(db, "client") as conn:
        assert conn.execute("SELECT count(*) FROM roar.interaction").fetchone() == (0,)


def test_explore_tries_pairs_stores_them_and_saves_a_curve(db, env_for, tmp_path):
    env_for(db)
    png = tmp_path / "curve.png"
    args = ["sim", "explore", "--objects", "box-small,ball-large,cup-large,tube-large,inverted-cup-large,box-xs"]
    args += [
        "--budget",
        "6",
        "--batch",
        "3",
        "--initial",
        "8",
        "--workers",
        "1",
        "--strategy",
        "both",
        "--out",
        str(png),
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert png.stat().st_size > 10_000
    assert "accuracy on untried pairs" in result.output
    with connect(db, "client") as conn:
        stored = conn.execute("SELECT count(*) FROM roar.interaction WHERE action = 'stack'").fetchone()[0]
    assert 8 + 6 <= stored <= 2 * (8 + 6)  # both strategies' tries, shared pairs stored once


def test_render_saves_before_and_after(tmp_path):
    png = tmp_path / "scene.png"
    result = runner.invoke(app, ["sim", "render", "--action", "stack", "--objects", "cup-small,ball-large",
                                 "--out", str(png)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "tumbled-over" in result.output
    assert png.stat().st_size > 10_000


def test_objects_json_lists_the_library():
    import json

    result = runner.invoke(app, ["sim", "objects", "--json"])
    library = json.loads(result.stdout)
    assert len(library) >= 83
    assert {"name", "shape", "dims"} <= set(library[0])
    assert len({o["shape"] for o in library}) >= 10


def test_perception_features_are_normalised_and_see_size():
    cid = world.client()
    features = perception.observe(cid, BY_NAME["box-medium"], np.random.default_rng(0))
    assert len(features) == len(perception.feature_names()) == 107
    for axis in "xyz":
        assert sum(features[f"normal_{axis}_{k}"] for k in range(8)) == pytest.approx(1.0, abs=1e-4)
    assert features["size_z"] == pytest.approx(0.08, abs=0.01)  # the box is 8 cm tall
    plate = perception.observe(cid, BY_NAME["plate-small"], np.random.default_rng(0))
    assert plate["size_z"] < 0.03
    noisy = perception.observe(cid, BY_NAME["box-medium"], np.random.default_rng(0), noise=True)
    assert noisy != features


def test_memory_stays_flat_because_the_world_is_reset():
    """resetSimulation frees shapes: the body count never grows across trials."""
    cid = world.client()
    for _ in range(20):
        dataset.run_task((0, dataset.Task("stack", "cup-small", "box-large")))
    assert world.pb.getNumBodies(physicsClientId=cid) == 3  # the table and the two objects, nothing left over
