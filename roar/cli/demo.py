"""``roar demo``: the whole product on the embedded database, from a fresh install, in about 70 s on 2 idle cores.

1. start PostgreSQL and migrate; 2. load the seed knowledge (Table 3.1, the
web-mined sample, the salad's predicates and the recipe's affordances), the
seed's wide-table example, NULL cells to fill, and a small simulated
poke/stack dataset (part of the stack matrix tried, the rest left to the
learner); 3. run the learning loop until every table is fresh; 4. show
cells that were NULL and are now predicted, and how good the predicted stack
cells are against the simulator; 5. plan the salad with the cucumber missing:
ROAR, over HTTP, proposes the banana; 6. plan the lowest tower of four objects
on ROAR's stack effects and build it in the simulator, monitored, writing
every observed effect back; 7. write figures; 8. say how to go on.
"""

from __future__ import annotations

import csv
import os
import threading
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from roar.cli.common import err, fail, load_settings, out
from roar.cli.planning import show_report
from roar.db import connect as dbconnect
from roar.db import demo, migrate
from roar.db.importer import import_file, import_records
from roar.reports import selection_blocks
from roar.seeding import SCENARIOS, load_shipped_knowledge

DEMO_OBJECTS = (
    "box-small", "box-large", "ball-large", "cup-large", "tube-large", "inverted-cup-large",
    "tall-block-large", "lying-cylinder-large", "plate-small", "bowl-medium",
)  # fmt: skip
PLANNING_THRESHOLD = 0.9  # a predicted affordance the planner acts on must be this sure
TRIED_FRACTION = 0.4  # of the stack matrix the demo stores; the learner predicts the rest
SCENE = ("banana", "carrot", "hand", "table", "board", "knife", "jar", "sand", "bowl", "spoon")
TOWER = ("cup-large", "bowl-medium", "box-small", "plate-small")  # the tower step's objects (of DEMO_OBJECTS)
TOWER_THRESHOLD = 0.5  # as `roar plan tower`: a predicted effect likelier than all the others together
DEMO_DATA = Path(__file__).resolve().parents[1] / "data" / "demo"  # the cells to fill, the wide table's rows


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
    _tower(settings, out_dir)
    _figures(settings, truth, out_dir)
    out.print(f"[bold]8.[/] done in {time.perf_counter() - started:.0f} s. Go on with:")
    out.print("   roar db psql                      # SQL: SELECT * FROM roar.affordance WHERE object = 'banana';")
    out.print('   psql "$(roar db url)"             # the same with your own psql')
    out.print("   roar worker                       # keep predictions fresh as you insert")
    out.print("   roar apikey create --name me      # then: roar api  (REST on http://127.0.0.1:8000/docs)")
    out.print("   roar plan salad --scene banana,hand,table,board,knife,jar,sand,bowl,spoon")
    out.print(f"   roar plan tower --objects {','.join(TOWER)} --execute")


def _load_knowledge(settings, workers: int) -> dict[tuple[str, str], str]:
    from roar.sim import dataset, objects

    with dbconnect.connect(settings, "client") as conn, dbconnect.connect(settings, "owner") as owner:
        table_3_1, mined, recipe, negatives, categories = load_shipped_knowledge(conn)
        out.print(
            f"[bold]2.[/] loaded the seed: Table 3.1 ({table_3_1.rows} rows), the web-mined sample "
            f"({mined.rows}), the salad recipe's {recipe.rows} affordance facts (source planner) and"
        )
        out.print(f"   {negatives.rows} common-sense negatives (roar/data/salad_negatives.tsv: not from the seed); "
                  f"the WordNet categories of {categories.rows} objects (roar/data/categories.tsv)")  # fmt: skip
        requests = import_file(conn, DEMO_DATA / "requests.tsv", "action_object")
        demo.create_wide_table(owner, conn, DEMO_DATA / "object_object_feature.tsv")
        out.print(f"   {requests.rows} NULL cells to fill (roar/data/demo/requests.tsv), and the seed report's wide "
                  f"table ({demo.WIDE_TABLE}) with carrot.rollable NULL")  # fmt: skip
        chosen = [objects.BY_NAME[n] for n in DEMO_OBJECTS]
        tasks = dataset.plan_tasks(chosen, ["front-poke", "side-poke", "top-poke", "push", "stack"])
        with _bar("simulating", len(tasks)) as (bar, job):
            results = []
            for interaction in dataset.simulate(tasks, seed=0, workers=workers):
                results.append(interaction)
                bar.advance(job)
        truth = {r.pair: r.effect for r in results if r.action == "stack"}
        pairs = sorted(truth)
        # the tower's own pairs are never tried: its plan (step 6) rests on what ROAR predicts for them
        triable = [p for p in pairs if not (p[0] in TOWER and p[1] in TOWER)]
        order = np.random.default_rng(0).permutation(len(triable))
        tried = {triable[i] for i in order[: int(TRIED_FRACTION * len(pairs))]}
        stored = [r.row() for r in results if r.action != "stack" or r.pair in tried]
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


def _requests() -> list[dict[str, str]]:
    with (DEMO_DATA / "requests.tsv").open(encoding="utf-8", newline="") as handle:
        return list(csv.DictReader(handle, delimiter="\t"))


def _learn(settings) -> None:
    """Run the learning loop in this process until no table has pending changes."""
    from roar.worker.loop import Worker

    with dbconnect.connect(settings, "client", autocommit=True) as conn:
        pending = demo.pending_tables(conn)
    started = time.perf_counter()
    with _bar("learning", pending) as (bar, job):
        stop = threading.Event()

        def watch() -> None:
            shown = -1  # the first poll says how many tables there are
            with dbconnect.connect(settings, "client", autocommit=True) as conn:
                while True:
                    stopped = stop.wait(0.2)  # then one last look: the line for the last table
                    done = pending - min(demo.pending_tables(conn), pending)
                    bar.update(job, completed=done)
                    if done > shown and not err.is_terminal:  # no live bar in a log or a pipe: a line per table
                        shown = done
                        err.print(f"   learning: {done} of {pending} table(s) fresh "
                                  f"({time.perf_counter() - started:.0f} s)", highlight=False)  # fmt: skip
                    if stopped:
                        return

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            Worker(settings, once=True).run()
        finally:
            stop.set()
            watcher.join()
    with dbconnect.connect(settings, "client") as conn:
        runs = demo.runs_since(conn, time.perf_counter() - started + 1)
        left = demo.pending_tables(conn)
    if left:
        raise fail(f"the learning loop left {left} table(s) with pending changes; see `roar status`")
    out.print(f"[bold]3.[/] learning loop: {len(runs)} refit(s), every table fresh")
    for table, learner, cells in runs:
        out.print(f"   {table}: {learner}, {cells} cells predicted")


def _show_predictions(settings, truth: dict[tuple[str, str], str]) -> None:
    """Every requested cell as ROAR filled it, and stack effects checked against the simulator and a baseline.

    No cherry-picking: the requested cells are fixed in roar/data/demo/requests.tsv, the
    stack rows are the three most and the three least confident predictions,
    and each table's held-out accuracy is printed beside the accuracy of
    always answering the most common observed value.
    """
    requested = [(r["action"], r["role"] or None, r["object"]) for r in _requests()]
    with dbconnect.connect(settings, "client") as conn:
        filled = demo.filled_cells(conn, requested)
        wide = [(obj, f"{column} (wide table)", value, confidence, "predicted")
                for obj, column, value, confidence in demo.predicted_wide_cells(conn)]  # fmt: skip
        stack = [(b, a, e, c) for b, a, e, source, c in demo.stack_cells(conn, DEMO_OBJECTS) if source == "predicted"]
        metrics = demo.latest_metrics(conn, ["roar.action_object", "roar.interaction"])
        common = demo.most_common_stack_effect(conn)
    view = Table(
        "object",
        "cell",
        "ROAR says",
        "confidence",
        "provenance",
        title="the cells that were NULL, filled",
        title_justify="left",
    )
    for obj, cell, value, confidence, provenance in [*filled, *wide]:
        view.add_row(obj, cell, str(value), f"{confidence:.2f}", provenance)
    ranked = sorted(stack, key=lambda r: -r[3])
    for below, above, effect, confidence in [*ranked[:3], *ranked[-3:]] if len(ranked) > 6 else ranked:
        verdict = "right" if truth.get((below, above)) == effect else f"wrong: {truth.get((below, above))}"
        view.add_row(f"{above} on {below}", "stack effect", effect, f"{confidence:.2f}", f"predicted ({verdict})")
    out.print("[bold]4.[/] what ROAR learned")
    out.print(view)
    for table, run_metrics in metrics.items():
        for matrix, block in selection_blocks(run_metrics):
            if matrix not in (None, "stack"):
                continue
            scores = block["candidates"]
            chosen = block["chosen"]
            others = ", ".join(f"{name} {c['log_loss']:.3f} ({c['accuracy']:.2f})" for name, c in scores.items()
                               if name != chosen and c.get("log_loss") is not None)  # fmt: skip
            baseline = block.get("majority", {}).get("accuracy")
            plain = f"{baseline:.2f}" if baseline is not None else "n/a"
            out.print(f"   {table}{' (stack)' if matrix else ''}: ROAR chose {chosen}, the lowest held-out log loss "
                      f"{scores[chosen]['log_loss']:.3f} (accuracy {scores[chosen]['accuracy']:.2f}; "
                      f"{block['folds']['scheme']}); the others: {others}; always the most common value, on the "
                      f"same held-out cells: accuracy {plain}")  # fmt: skip
    out.print(
        "   (log loss, a proper score, judges the confidence too: a right answer given at 0.55 is worth less "
        "than one given at 0.95, and a confident wrong one costs most)"
    )
    if stack:
        right = np.mean([truth.get((b, a)) == e for b, a, e, _ in stack])
        always = float(np.mean([truth.get((b, a)) == common for b, a, _, _ in stack])) if common else 0.0
        baseline = f"always '{common}', the most common tried effect: {100 * always:.0f} %" if common else ""
        out.print(f"   {len(stack)} untried stack pairs predicted: {100 * right:.0f} % agree with the simulator "
                  f"({baseline})")  # fmt: skip


def _plan_with_replacement(settings) -> None:
    from roar.api.serve import serving
    from roar.planning.adapters.database import DatabaseKnowledge
    from roar.planning.adapters.http import HttpReplacements
    from roar.planning.language import load_domain, load_problem
    from roar.planning.monitor import ReplacementError, monitor

    domain = load_domain(SCENARIOS / "salad.pks")
    problem = load_problem(SCENARIOS / "salad.problem")
    out.print(f"[bold]5.[/] the salad plan; the scene has no cucumber: {', '.join(SCENE)}")
    with dbconnect.connect(settings, "client") as conn, serving(settings) as api:
        try:
            report = monitor(domain, problem, list(SCENE), DatabaseKnowledge(conn), HttpReplacements(api),
                             PLANNING_THRESHOLD)  # fmt: skip
        except ReplacementError as exc:
            raise fail(str(exc)) from exc
    out.print(f"   (replacements asked over HTTP from {api}/v1/replacements)")
    show_report(report)


def _tower(settings, out_dir: Path) -> None:
    """The lowest tower of TOWER on ROAR's knowledge, built in the simulator by the monitor, every step written back."""
    from roar.cli.tower import LearningLoop, Narrator, held_out_for, show_summary, tower_figure
    from roar.planning.adapters.database import DatabaseEffects, DatabaseFreshness, DatabaseWriteBack
    from roar.planning.tower_monitor import build_tower, knowledge_planner
    from roar.planning.towers import tower_domain
    from roar.towers import SimTowerWorld

    out.print(f"[bold]6.[/] the lowest tower of {', '.join(TOWER)} on ROAR's stack effects, built in the simulator")
    world = SimTowerWorld(seed=0)
    with dbconnect.connect(settings, "client") as conn:
        write_back = DatabaseWriteBack(conn)
        planner = knowledge_planner(tower_domain(), DatabaseEffects(conn), TOWER_THRESHOLD)
        with LearningLoop(settings, DatabaseFreshness(conn, ["roar.interaction"])) as freshness:
            run = build_tower(TOWER, planner, world, write_back, freshness, 60.0,
                              observer=Narrator(held_out_for(conn)))  # fmt: skip
    show_summary(run, str(write_back.execution))
    tower_figure(run, world.picture() if run.steps else None, out_dir / "tower.png")


def _fitter(chosen: str):
    """Each learning-curve step's learner: the candidate the database chose for the stack matrix, fitted on the
    pairs tried so far (the stacked pool and the constant go through the whole selection, as the worker does)."""
    from roar.worker import engine
    from roar.worker.candidates import Cells, relation

    entries = {e.candidate.name: e for e in relation()}  # of two entries of one name, the full table's

    def fit(tried, features, seed):
        if len(set(tried.values())) < 2:
            return None
        cells = Cells(np.array(list(tried), dtype=object), np.array(list(tried.values())), (features, features), True)
        if chosen in entries:
            return entries[chosen].candidate.fit(cells)
        return engine.select(cells, seed)

    return fit


def _figures(settings, truth: dict[tuple[str, str], str], out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from roar import exploration
    from roar.sim import dataset, objects, render

    names = list(DEMO_OBJECTS)
    effects = sorted(set(truth.values()))
    with dbconnect.connect(settings, "client") as conn:
        rows = demo.stack_cells(conn, names)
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
    from matplotlib.colors import ListedColormap

    from roar.reports import EFFECT_COLOURS

    cmap = ListedColormap([EFFECT_COLOURS.get(e, "#ffffff") for e in effects])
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
    with dbconnect.connect(settings, "client") as conn:
        chosen = demo.latest_metrics(conn, ["roar.interaction"]).get("roar.interaction", {}).get("stack", {}).get(
            "chosen", "factorization")  # fmt: skip
    fit = _fitter(chosen)
    curves = [
        exploration.explore(lookup, s, 40, lambda pairs: [lookup[p] for p in pairs], 8, 10, 0, features, fit=fit)
        for s in exploration.STRATEGIES
    ]
    active, chance = (next(c for c in curves if c.strategy == name) for name in ("active", "random"))
    verdict = exploration.verdict(active, chance)
    exploration.plot(curves, out_dir / "learning_curve.png", f"stack effects ({chosen}): {verdict.outcome.value}",
                     len(truth))  # fmt: skip
    render.render("stack", [objects.BY_NAME["ball-large"], objects.BY_NAME["cup-large"]],
                  out_dir / "simulator.png")  # fmt: skip
    out.print(f"[bold]7.[/] figures in {out_dir}/: relation_matrix.png, learning_curve.png, simulator.png, tower.png")
    out.print(f"   learning_curve.png, active learning against random choice of the next pairs, with the learner "
              f"ROAR chose for the stack matrix ({chosen}): {verdict}")  # fmt: skip
