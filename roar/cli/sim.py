"""``roar sim``: the pybullet simulator as a data source for ROAR."""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from pathlib import Path
from typing import Annotated

import psycopg
import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from roar.cli.common import ensure_migrated, err, fail, load_settings, out, shown
from roar.cli.groups import FullHelpGroup
from roar.db import connect as dbconnect
from roar.db.importer import ImportRejected, import_records
from roar.sim import objects
from roar.sim.effects import ACTIONS

sim_app = typer.Typer(
    cls=FullHelpGroup,
    rich_markup_mode=None,
    help="Simulate poke, push and stack interactions with pybullet (headless) and store them in ROAR.",
    no_args_is_help=True,
)

ObjectsOption = Annotated[
    str, typer.Option("--objects", help="'all' or a comma-separated list of names (see `roar sim objects`).")
]
SeedOption = Annotated[int, typer.Option("--seed", help="Random seed: the same seed gives the same dataset.")]
WorkersOption = Annotated[
    int, typer.Option("--workers", min=0, help="Parallel simulator processes (default 0: one per CPU).")
]
BATCH_ROWS = 1000


def _objects(spec: str) -> list[objects.SimObject]:
    try:
        return objects.select(spec)
    except objects.UnknownObject as exc:
        raise fail(str(exc), 2) from exc


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=err,
    )


def _connect_client() -> psycopg.Connection:
    settings = load_settings()
    ensure_migrated(settings)
    return dbconnect.connect(settings, "client")


@sim_app.command("objects")
def objects_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list of {name, shape, dims}.")] = False,
) -> None:
    """List the object library: name, shape class, dimensions (m), mass (kg)."""
    if as_json:
        print(objects.library_json())
        return
    view = Table("name", "shape", "dims (m)", "mass (kg)", "opening", title=f"{len(objects.LIBRARY)} objects")
    for o in objects.LIBRARY:
        view.add_row(o.name, o.shape, " × ".join(f"{d:.3f}" for d in o.dims), f"{o.mass:.3f}", o.hollow or "")
    out.print(view)


@sim_app.command("run")
def run_command(
    objects_spec: ObjectsOption = "all",
    actions_spec: Annotated[
        str, typer.Option("--actions", help=f"Comma-separated, from: {', '.join(ACTIONS)}.")
    ] = ",".join(ACTIONS),
    seed: SeedOption = 0,
    workers: WorkersOption = 0,
    out_file: Annotated[
        Path | None, typer.Option("--out", help="Write a CSV here instead of into the database.")
    ] = None,
    features: Annotated[
        bool, typer.Option("--features/--no-features", help="Also look at each object and store its shape features.")
    ] = True,
    noise: Annotated[bool, typer.Option("--noise", help="Add Kinect-like depth noise to the camera.")] = False,
) -> None:
    """Run every single-object action on every object and stack on every ordered pair.

    Results go to roar.interaction (source 'sim', continuous effects in
    details) in batches, and the objects' shape features to
    roar.object_feature, or to a CSV with --out (columns action, object,
    other_object, effect, then the continuous effects). For stack, object is
    the one below and other_object the one released onto it. Re-running with
    the same seed writes the same rows again, without duplicates.
    """
    from roar.sim import actions, dataset

    chosen = _objects(objects_spec)
    workers = workers or os.cpu_count() or 1
    try:
        tasks = dataset.plan_tasks(chosen, [a.strip() for a in actions_spec.split(",") if a.strip()])
    except actions.UnknownAction as exc:
        raise fail(str(exc), 2) from exc
    if not tasks:
        raise fail("nothing to simulate (stack needs at least two objects)", 2)
    conn = None if out_file else _connect_client()
    started = time.perf_counter()
    effects: Counter[tuple[str, str]] = Counter()
    try:
        with _progress() as bar:
            job = bar.add_task("simulating", total=len(tasks), rate="")

            def counted():
                for done, interaction in enumerate(dataset.simulate(tasks, seed, workers), 1):
                    effects[(interaction.action, interaction.effect)] += 1
                    rate = done / (time.perf_counter() - started)
                    bar.update(job, completed=done, rate=f"{rate:.0f}/s")
                    yield interaction

            if out_file is not None:
                count = dataset.write_csv(out_file, counted())
            elif conn is not None:
                count = 0
                for chunk in dataset.batched(counted(), BATCH_ROWS):
                    import_records(conn, [i.row() for i in chunk], "interaction", "sim", label="interaction")
                    count += len(chunk)
            if features and conn is not None:
                seen = bar.add_task("observing", total=len(chosen), rate="")
                records = []
                for name, values in dataset.observe_all(chosen, seed, noise, workers):
                    records += [{"object": name, "feature": f, "value": v} for f, v in values.items()]
                    bar.advance(seen)
                import_records(conn, records, "object_feature", "sim", label="feature")
    except ImportRejected as exc:
        raise fail(str(exc)) from exc
    finally:
        if conn is not None:
            conn.close()
    elapsed = time.perf_counter() - started
    where = str(out_file) if out_file else "roar.interaction"
    out.print(f"simulated {count} interactions in {elapsed:.1f} s ({count / elapsed:.1f}/s) → {shown(where)}")
    view = Table("action", "effect", "count", title="effects")
    for (action, effect), n in sorted(effects.items()):
        view.add_row(action, effect, str(n))
    out.print(view)


@sim_app.command("explore")
def explore_command(
    action: Annotated[str, typer.Option("--action", help="A paired action (stack).")] = "stack",
    budget: Annotated[int, typer.Option("--budget", help="Interactions to spend beyond the initial ones.")] = 200,
    strategy: Annotated[
        str, typer.Option("--strategy", help="active (least confident first), random, or both to compare.")
    ] = "active",
    objects_spec: ObjectsOption = "all",
    batch: Annotated[int, typer.Option("--batch", min=1, help="Pairs tried between refits.")] = 10,
    initial: Annotated[int, typer.Option("--initial", min=2, help="Random pairs tried first.")] = 20,
    seed: SeedOption = 0,
    workers: WorkersOption = 0,
    truth_file: Annotated[
        Path | None, typer.Option("--truth", help="Reuse a `roar sim run --out` CSV as the full matrix.")
    ] = None,
    store: Annotated[
        bool, typer.Option("--store/--no-store", help="Insert every tried interaction into roar.interaction.")
    ] = True,
    out_file: Annotated[Path, typer.Option("--out", help="Learning-curve PNG.")] = Path("explore.png"),
) -> None:
    """Active learning with real physics: simulate the pairs ROAR is least sure about, track accuracy.

    The full matrix is simulated first (or read from --truth) so that every
    step's accuracy is measured on all untried pairs. Prints the curve and
    saves it as a PNG.
    """
    from roar import exploration
    from roar.sim import dataset

    if action != "stack":
        raise fail(f"explore needs a paired action; '{action}' is not one (use stack)", 2)
    strategies = list(exploration.STRATEGIES) if strategy == "both" else [strategy]
    if strategy != "both" and strategy not in exploration.STRATEGIES:
        raise fail(f"unknown strategy '{strategy}' (choose active, random or both)", 2)
    if budget < 1:
        raise fail("--budget must be at least 1", 2)
    chosen = _objects(objects_spec)
    workers = workers or os.cpu_count() or 1
    if len(chosen) < 3:
        raise fail("explore needs at least three objects", 2)
    tasks = dataset.plan_tasks(chosen, ["stack"])
    if initial + budget > len(tasks):
        raise fail(f"--initial + --budget ({initial + budget}) exceeds the {len(tasks)} pairs", 2)
    truth = _truth(truth_file, tasks, seed, workers)
    features = {name: list(v.values()) for name, v in dataset.observe_all(chosen, seed, False, workers)}
    conn = _connect_client() if store else None

    def simulate(pairs: list[tuple[str, str]]) -> list[str]:
        done = list(dataset.simulate([dataset.Task("stack", above, below) for below, above in pairs], seed, 1))
        if conn is not None:
            import_records(conn, [i.row() for i in done], "interaction", "sim", label="interaction")
        return [i.effect for i in done]

    curves = []
    try:
        for name in strategies:
            with _progress() as bar:
                job = bar.add_task(f"exploring ({name})", total=budget, rate="")

                def show(curve: exploration.Curve, new: list, job: TaskID = job, bar: Progress = bar) -> None:
                    tried = (curve.tried[-1] if curve.tried else 0) + len(new) - initial
                    bar.update(job, completed=max(0, tried),
                               rate=f"acc {curve.accuracy[-1]:.3f}" if curve.accuracy else "")  # fmt: skip

                curve = exploration.explore(truth, name, budget, simulate, batch, initial, seed, features, on_step=show)
            curves.append(curve)
    except ValueError as exc:
        raise fail(str(exc), 2) from exc
    finally:
        if conn is not None:
            conn.close()
    exploration.plot(curves, out_file, f"{action}: {len(chosen)} objects, batch {batch}", len(tasks))
    view = Table("pairs tried", *(c.strategy for c in curves), title="accuracy on untried pairs")
    for k, tried in enumerate(curves[0].tried):
        view.add_row(str(tried), *(f"{c.accuracy[k]:.3f}" for c in curves))
    out.print(view)
    out.print(f"learning curve saved to {shown(out_file)}")


def _truth(path: Path | None, tasks: list, seed: int, workers: int) -> dict[tuple[str, str], str]:
    from roar.sim import dataset

    wanted = {(t.below, t.above) for t in tasks}
    if path is not None:
        if not path.is_file():
            raise fail(f"no such file: {path}", 2)
        rows = [r for r in dataset.read_csv(path) if r.get("action") == "stack"]
        truth = {
            (r["object"], r["other_object"]): r["effect"] for r in rows if (r["object"], r["other_object"]) in wanted
        }
        if len(truth) < len(wanted):
            raise fail(f"{path} has {len(truth)} of the {len(wanted)} stack pairs of these objects", 2)
        return truth
    with _progress() as bar:
        job = bar.add_task("simulating the full matrix", total=len(tasks), rate="")
        truth = {}
        for interaction in dataset.simulate(tasks, seed, workers):
            truth[interaction.pair] = interaction.effect
            bar.advance(job)
    return truth


@sim_app.command("render")
def render_command(
    action: Annotated[str, typer.Option("--action", help=f"One of {', '.join(ACTIONS)}.")],
    objects_spec: Annotated[
        str, typer.Option("--objects", help="One object, or for stack: the released one, then the one below.")
    ],
    out_file: Annotated[Path, typer.Option("--out", help="PNG file with before | after.")] = Path("scene.png"),
    seed: SeedOption = 0,
) -> None:
    """Save before/after pictures of one interaction, and print its effect."""
    from roar.sim import actions, render

    chosen = _objects(objects_spec)
    try:
        result = render.render(action, chosen, out_file, seed)
    except actions.UnknownAction as exc:
        raise fail(str(exc), 2) from exc
    out.print(f"{action} → {result.effect}; details {json.dumps(result.details)}")
    out.print(f"saved {shown(out_file)}")
