"""``roar demo``: the whole product on the embedded database, from a fresh install, in about 20 s on 2 cores.

1. start PostgreSQL and migrate; 2. load the seed knowledge (Table 3.1, the
web-mined sample, the salad's predicates and the recipe's affordances), the
seed's wide-table example, NULL cells to fill, and a small simulated
poke/stack dataset (part of the stack matrix tried, the rest left to the
learner); 3. run the learning loop until every table is fresh; 4. show
cells that were NULL and are now predicted, and how good the predicted stack
cells are against the simulator; 5. plan the salad with the cucumber missing:
ROAR, over HTTP, proposes the banana; 6. write figures; 7. say how to go on.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from roar.cli_plan import SCENARIOS, load_shipped_knowledge, show_report
from roar.clitools import err, fail, load_settings, out
from roar.db import connect as dbconnect
from roar.db import migrate
from roar.db.importer import import_records
from roar.db.predicates import predicate_map

DEMO_OBJECTS = (
    "box-small", "box-large", "ball-large", "cup-large", "tube-large", "inverted-cup-large",
    "tall-block-large", "lying-cylinder-large", "plate-small", "bowl-medium",
)  # fmt: skip
PLANNING_THRESHOLD = 0.9  # a predicted affordance the planner acts on must be this sure
TRIED_FRACTION = 0.4  # of the stack matrix the demo stores; the learner predicts the rest
SCENE = ("banana", "carrot", "hand", "table", "board", "knife", "jar", "sand", "bowl", "spoon")
WIDE_TABLE = (
    "CREATE TABLE IF NOT EXISTS public.object_object_feature "
    "(object text PRIMARY KEY, cutable boolean, rollable boolean, main_color text, edible boolean)"
)
WIDE_ROWS = (
    "INSERT INTO public.object_object_feature VALUES ('ball', false, true, 'red', false), "
    "('cucumber', true, true, 'green', true), ('box', false, false, 'brown', false), "
    "('apple', true, true, 'red', true), ('knife', false, false, 'grey', false), "
    "('banana', true, false, 'yellow', true) ON CONFLICT DO NOTHING"
)
SEED_INSERT = (  # the seed report's example, as written (typos fixed)
    "INSERT INTO object_object_feature (object, cutable, rollable, main_color, edible) "
    "VALUES ('carrot', true, NULL, 'orange', true) ON CONFLICT DO NOTHING"
)
NULL_REQUESTS = [  # cells a user asks ROAR to fill; chosen before any run, shown whatever ROAR answers
    {"action": "cut", "role": None, "object": "carrot", "relation": None},
    {"action": "drop", "role": None, "object": "carrot", "relation": None},
    {"action": "pick place", "role": None, "object": "carrot", "relation": None},
    {"action": "pick place", "role": None, "object": "knife", "relation": None},
    {"action": "drop", "role": None, "object": "spoon", "relation": None},
]


def demo_command(
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for the figures.")] = Path("roar-demo"),
    workers: Annotated[int, typer.Option("--workers", min=0, help="Simulator processes (0: one per CPU).")] = 0,
) -> None:
    """Run the whole product once: database, knowledge, simulator, learning loop, planner with replacement."""
    started = time.perf_counter()
    settings = load_settings()
    url = dbconnect.owner_url(settings)
    migrate.upgrade(url)
    where = f"embedded PostgreSQL in {settings.pgdata}" if settings.embedded else "ROAR_DATABASE_URL"
    out.print(f"[bold]1.[/] database ready ({where}), schema at revision {migrate.head_revision()}")
    settings = settings.model_copy(update={"database_url": url})  # started once; every part connects to it
    truth = _load_knowledge(settings, workers or os.cpu_count() or 1)
    _learn(settings)
    _show_predictions(settings, truth)
    _plan_with_replacement(settings)
    out_dir.mkdir(parents=True, exist_ok=True)
    _figures(settings, truth, out_dir)
    out.print(f"[bold]7.[/] done in {time.perf_counter() - started:.0f} s. Go on with:")
    out.print("   roar db psql                      # SQL: SELECT * FROM roar.affordance WHERE object = 'banana';")
    out.print('   psql "$(roar db url)"             # the same with your own psql')
    out.print("   roar worker                       # keep predictions fresh as you insert")
    out.print("   roar apikey create --name me      # then: roar api  (REST on http://127.0.0.1:8000/docs)")
    out.print("   roar plan salad --scene banana,hand,table,board,knife,jar,sand,bowl,spoon")


def _load_knowledge(settings, workers: int) -> dict[tuple[str, str], str]:
    from sim import dataset, objects

    with dbconnect.connect(settings, "client") as conn:
        table_3_1, mined, recipe, negatives = load_shipped_knowledge(conn)
        out.print(f"[bold]2.[/] loaded the seed: Table 3.1 ({table_3_1.rows} rows), the web-mined sample "
                  f"({mined.rows}), the salad recipe's {recipe.rows} affordance facts (source planner) and")
        out.print(f"   {negatives.rows} common-sense negatives (roar/data/salad_negatives.tsv: not from the seed)")
        import_records(conn, NULL_REQUESTS, "action_object", label="request")
        with conn.transaction():
            conn.execute(WIDE_TABLE)
            conn.execute(WIDE_ROWS)
            watched = conn.execute(
                "SELECT 1 FROM roar.watched_table WHERE table_name = 'public.object_object_feature'"
            ).fetchone()
            if not watched:
                conn.execute("SELECT roar.watch('public.object_object_feature')")
            conn.execute(SEED_INSERT)
        out.print(f"   {len(NULL_REQUESTS)} NULL cells to fill, and the seed's wide table with carrot.rollable NULL")
        chosen = [objects.BY_NAME[n] for n in DEMO_OBJECTS]
        tasks = dataset.plan_tasks(chosen, ["front-poke", "side-poke", "top-poke", "push", "stack"])
        with _bar("simulating", len(tasks)) as (bar, job):
            results = []
            for interaction in dataset.simulate(tasks, seed=0, workers=workers):
                results.append(interaction)
                bar.advance(job)
        truth = {(r.object, r.other_object): r.effect for r in results if r.action == "stack"}
        pairs = sorted(truth)
        tried = {pairs[i] for i in np.random.default_rng(0).permutation(len(pairs))[: int(TRIED_FRACTION * len(pairs))]}
        stored = [r.row() for r in results if r.action != "stack" or (r.object, r.other_object) in tried]
        import_records(conn, stored, "interaction", "sim", label="interaction")
        features = [
            {"object": name, "feature": f, "value": v}
            for name, values in dataset.observe_all(chosen, seed=0, workers=workers)
            for f, v in values.items()
        ]
        import_records(conn, features, "object_feature", "sim", label="feature")
    out.print(
        f"   simulated {len(results)} interactions on {len(chosen)} objects; stored the pokes and "
        f"{len(tried)} of {len(pairs)} stack pairs, and {len(features)} shape features"
    )
    return truth


class _bar:
    def __init__(self, what: str, total: int) -> None:
        self.progress = Progress(TextColumn(f"   {what}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                                 TimeElapsedColumn(), console=err, transient=True)  # fmt: skip
        self.total = total

    def __enter__(self):
        self.progress.start()
        return self.progress, self.progress.add_task("", total=self.total)

    def __exit__(self, *exc) -> None:
        self.progress.stop()


def _learn(settings) -> None:
    """Run the learning loop in this process until no table has pending changes."""
    from roar.worker.loop import Worker

    with dbconnect.connect(settings, "client", autocommit=True) as conn:
        pending = [r[0] for r in conn.execute("SELECT table_name FROM roar.freshness WHERE pending_changes > 0")]
    started = time.perf_counter()
    with _bar("learning", len(pending)) as (bar, job):
        stop = threading.Event()

        def watch() -> None:
            with dbconnect.connect(settings, "client", autocommit=True) as conn:
                while not stop.wait(0.2):
                    left = conn.execute("SELECT count(*) FROM roar.freshness WHERE pending_changes > 0").fetchone()[0]
                    bar.update(job, completed=len(pending) - min(left, len(pending)))

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        Worker(settings, once=True).run()
        stop.set()
        watcher.join()
    with dbconnect.connect(settings, "client") as conn:
        runs = conn.execute(
            "SELECT table_name, learner, cells_predicted FROM roar.model_run WHERE status = 'finished' "
            "AND finished_at >= now() - make_interval(secs => %s) ORDER BY id",
            (time.perf_counter() - started + 1,),
        ).fetchall()
        left = conn.execute("SELECT count(*) FROM roar.freshness WHERE pending_changes > 0").fetchone()[0]
    if left:
        raise fail(f"the learning loop left {left} table(s) with pending changes; see `roar status`")
    out.print(f"[bold]3.[/] learning loop: {len(runs)} refit(s), every table fresh")
    for table, learner, cells in runs:
        out.print(f"   {table}: {learner}, {cells} cells predicted")


def _show_predictions(settings, truth: dict[tuple[str, str], str]) -> None:
    """Every requested cell as ROAR filled it, and stack effects checked against the simulator and a baseline.

    No cherry-picking: the requested cells are fixed in NULL_REQUESTS, the
    stack rows are the three most and the three least confident predictions,
    and each table's held-out accuracy is printed beside the accuracy of
    always answering the most common observed value.
    """
    with dbconnect.connect(settings, "client") as conn:
        filled = conn.execute(
            "SELECT object, action || coalesce('/' || role, ''), relation, confidence, provenance FROM roar.affordance "
            "WHERE (object, action, coalesce(role, '')) IN "
            "(SELECT * FROM unnest(%s::text[], %s::text[], %s::text[])) ORDER BY object, 2",
            ([r["object"] for r in NULL_REQUESTS], [r["action"] for r in NULL_REQUESTS],
             [r["role"] or "" for r in NULL_REQUESTS]),
        ).fetchall()  # fmt: skip
        wide = conn.execute(
            "SELECT 'carrot', 'rollable (wide table)', value::boolean, confidence, 'predicted' "
            "FROM roar.predicted_cell "
            "WHERE table_name = 'public.object_object_feature' AND row_key->>'object' = 'carrot'"
        ).fetchall()
        stack = conn.execute(
            "SELECT object, other_object, effect, confidence FROM roar.interaction "
            "WHERE action = 'stack' AND source = 'predicted' AND object = ANY(%s) AND other_object = ANY(%s)",
            (list(DEMO_OBJECTS), list(DEMO_OBJECTS)),
        ).fetchall()
        held_out = conn.execute(
            "SELECT DISTINCT ON (table_name) table_name, coalesce(metrics->>'cv_accuracy', "
            "metrics->'stack'->>'cv_accuracy') FROM roar.model_run WHERE status = 'finished' "
            "AND table_name IN ('roar.action_object', 'roar.interaction') ORDER BY table_name, id DESC"
        ).fetchall()
        majority = dict(conn.execute(
            "SELECT 'roar.action_object', max(n)::float / sum(n) FROM (SELECT count(*) AS n FROM roar.affordance "
            "WHERE provenance = 'observed' GROUP BY relation) v UNION ALL "
            "SELECT 'roar.interaction', max(n)::float / sum(n) FROM (SELECT count(*) AS n FROM roar.interaction "
            "WHERE action = 'stack' AND source <> 'predicted' AND effect IS NOT NULL GROUP BY effect) w"
        ).fetchall())  # fmt: skip
        common = conn.execute(
            "SELECT effect FROM roar.interaction WHERE action = 'stack' AND source <> 'predicted' "
            "AND effect IS NOT NULL GROUP BY effect ORDER BY count(*) DESC, effect LIMIT 1"
        ).fetchone()
    view = Table("object", "cell", "ROAR says", "confidence", "provenance", title="cells that were NULL, filled")
    for obj, cell, value, confidence, provenance in [*filled, *wide]:
        view.add_row(obj, cell, str(value), f"{confidence:.2f}", provenance)
    ranked = sorted(stack, key=lambda r: -r[3])
    for below, above, effect, confidence in [*ranked[:3], *ranked[-3:]] if len(ranked) > 6 else ranked:
        right = "right" if truth.get((below, above)) == effect else f"wrong: {truth.get((below, above))}"
        view.add_row(f"{above} on {below}", "stack effect", effect, f"{confidence:.2f}", f"predicted ({right})")
    out.print("[bold]4.[/]", view)
    for table, accuracy in held_out:
        if accuracy is not None:
            out.print(f"   {table}: held-out accuracy {float(accuracy):.2f} (cross-validated on the observed cells); "
                      f"always the most common observed value: {majority.get(table, 0.0):.2f}")  # fmt: skip
    if stack:
        right = np.mean([truth.get((b, a)) == e for b, a, e, _ in stack])
        plain = np.mean([truth.get((b, a)) == common[0] for b, a, _, _ in stack]) if common else 0.0
        baseline = f"always '{common[0]}', the most common tried effect: {100 * plain:.0f} %" if common else ""
        out.print(f"   {len(stack)} untried stack pairs predicted: {100 * right:.0f} % agree with the simulator "
                  f"({baseline})")  # fmt: skip


def _plan_with_replacement(settings) -> None:
    from roar.api.serve import serving
    from roar.planning import affordances
    from roar.planning.language import load_domain, load_problem
    from roar.planning.monitor import ReplacementError, monitor

    domain = load_domain(SCENARIOS / "salad.pks")
    problem = load_problem(SCENARIOS / "salad.problem")
    out.print(f"[bold]5.[/] the salad plan; the scene has no cucumber: {', '.join(SCENE)}")
    with dbconnect.connect(settings, "client") as conn, serving(settings) as api:
        mapping = predicate_map(conn)

        facts_for = affordances.roar_facts(conn, domain, mapping, PLANNING_THRESHOLD)
        try:
            report = monitor(domain, problem, list(SCENE), api, mapping, facts_for)
        except ReplacementError as exc:
            raise fail(str(exc)) from exc
    out.print(f"   (replacements asked over HTTP from {api}/v1/replacements)")
    show_report(report)


def _figures(settings, truth: dict[tuple[str, str], str], out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim import dataset, explore, objects, render

    names = list(DEMO_OBJECTS)
    effects = sorted(set(truth.values()))
    with dbconnect.connect(settings, "client") as conn:
        rows = conn.execute(
            "SELECT object, other_object, effect, source, confidence FROM roar.interaction WHERE action = 'stack' "
            "AND object = ANY(%s) AND other_object = ANY(%s) AND effect IS NOT NULL",
            (names, names),
        ).fetchall()
    observed = np.full((len(names), len(names)), np.nan)
    predicted = np.full_like(observed, np.nan)
    actual = np.full_like(observed, np.nan)
    for (below, above), effect in truth.items():
        actual[names.index(below), names.index(above)] = effects.index(effect)
    for below, above, effect, source, _ in rows:
        if effect in effects:
            target = predicted if source == "predicted" else observed
            target[names.index(below), names.index(above)] = effects.index(effect)
    figure, axes = plt.subplots(1, 3, figsize=(18, 6), layout="constrained")
    cmap = plt.get_cmap("tab10", len(effects))
    for axis, matrix, title in (
        (axes[0], observed, "observed (tried in the simulator)"),
        (axes[1], np.where(np.isnan(observed), predicted, observed), "ROAR: observed + predicted"),
        (axes[2], actual, "simulator, every pair"),
    ):
        image = axis.imshow(matrix, cmap=cmap, vmin=-0.5, vmax=len(effects) - 0.5)
        axis.set_title(title)
        axis.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
        axis.set_yticks(range(len(names)), names, fontsize=7)
        axis.set_xlabel("released object")
        axis.set_ylabel("object below")
    bar = figure.colorbar(image, ax=axes, ticks=range(len(effects)), fraction=0.02)
    bar.ax.set_yticklabels(effects)
    figure.savefig(out_dir / "relation_matrix.png", dpi=100, bbox_inches="tight")
    plt.close(figure)

    chosen = [objects.BY_NAME[n] for n in names]
    features = {name: list(v.values()) for name, v in dataset.observe_all(chosen, seed=0)}
    lookup = {pair: effect for pair, effect in truth.items()}
    # the pairs' effects were simulated in step 2 (same seed), so the curve reads them instead of re-running them
    curves = [
        explore.explore(lookup, s, 40, lambda pairs: [lookup[p] for p in pairs], 8, 10, 0, features)
        for s in explore.STRATEGIES
    ]
    active, chance = (next(c for c in curves if c.strategy == name) for name in ("active", "random"))
    ahead = sum(a >= r for a, r in zip(active.accuracy, chance.accuracy, strict=True))
    verdict = f"active >= random at {ahead} of {len(chance.accuracy)} points"
    explore.plot(curves, out_dir / "learning_curve.png", f"stack effects: {verdict}", len(truth))
    render.render("stack", [objects.BY_NAME["ball-large"], objects.BY_NAME["cup-large"]],
                  out_dir / "simulator.png")  # fmt: skip
    out.print(f"[bold]6.[/] figures in {out_dir}/: relation_matrix.png, learning_curve.png, simulator.png")
    out.print(f"   learning_curve.png, active learning against random choice of the next pairs: {verdict} "
              f"(mean accuracy {np.mean(active.accuracy):.2f} vs {np.mean(chance.accuracy):.2f})")  # fmt: skip
