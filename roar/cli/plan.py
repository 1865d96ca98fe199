"""``roar plan``: the knowledge-level planner and the plan-execution monitor with replacement through ROAR."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from roar.cli.common import ensure_migrated, err, fail, load_settings, out, shown
from roar.db import catalog
from roar.db import connect as dbconnect
from roar.planning.model import Domain, Problem, Step
from roar.seeding import SCENARIOS


def _scenario(name: str, domain: Path | None, problem: Path | None) -> tuple[Domain, Problem]:
    from roar.planning.language import PlanningSyntaxError, load_domain, load_problem

    shipped = sorted(p.stem for p in SCENARIOS.glob("*.pks"))
    known = ", ".join(shipped)
    # a name picks a shipped scenario, never a path: `roar plan ../../x` read files outside the planner's data
    if (domain is None or problem is None) and name not in shipped:
        raise fail(f"unknown scenario {name!r} (shipped: {known}; for files of your own, --domain and --problem)", 2)
    domain = domain or SCENARIOS / f"{name}.pks"
    problem = problem or SCENARIOS / f"{name}.problem"
    for path in (domain, problem):
        if not path.is_file():
            raise fail(f"no such file: {path} (shipped scenarios: {known}; or pass --domain and --problem)", 2)
    try:
        return load_domain(domain), load_problem(problem)
    except PlanningSyntaxError as exc:
        raise fail(str(exc), 2) from exc


def show_plan(title: str, steps: list[Step]) -> None:
    out.print(f"[bold]{shown(title)}[/]")
    for step in steps:
        out.print(f"  {step}", highlight=False, markup=False)  # a problem file's names


def plan_command(
    scenario: Annotated[
        str,
        typer.Argument(help="salad (a shipped scenario, or any name with --domain and --problem), or tower."),
    ],
    scene: Annotated[
        str | None, typer.Option("--scene", help="Comma-separated objects present; missing ones are replaced.")
    ] = None,
    domain_file: Annotated[Path | None, typer.Option("--domain", help="Domain file in PKS notation.")] = None,
    problem_file: Annotated[Path | None, typer.Option("--problem", help="Problem file.")] = None,
    api: Annotated[
        str | None,
        typer.Option(
            "--api",
            help="ROAR API base URL. Default: ROAR_API_HOST/PORT if a `roar api` answers there, else an API "
            "served inside this command on a free loopback port.",
        ),
    ] = None,
    threshold: Annotated[
        float | None,
        typer.Option(
            "--threshold",
            min=0.5,
            max=1.0,
            help="A prediction is a fact when p > this (an affordance; default 0.9) or p ≥ this (a tower's stack "
            "effect; default 0.5).",
        ),
    ] = None,
    min_confidence: Annotated[
        float, typer.Option("--min-confidence", min=0.0, max=1.0, help="Least probability of a replacement.")
    ] = 0.5,
    offline: Annotated[
        bool, typer.Option("--offline", help="Use the problem file's own affordance facts, not ROAR's.")
    ] = False,
    validate: Annotated[
        bool, typer.Option("--validate", help="Check the plan with unified-planning and compare with pyperplan.")
    ] = False,
    pddl_out: Annotated[
        Path | None, typer.Option("--pddl-out", help="Also write domain.pddl/problem.pddl here.")
    ] = None,
    objects_spec: Annotated[
        str | None, typer.Option("--objects", help="tower: the simulator's objects to stack (see `roar sim objects`).")
    ] = None,
    execute: Annotated[
        bool, typer.Option("--execute", help="tower: build it in the simulator, monitored, re-planning on deviations.")
    ] = False,
    seed: Annotated[int, typer.Option("--seed", help="tower --execute: the simulator's random seed.")] = 0,
    wait: Annotated[
        float, typer.Option("--wait", min=0.0, help="tower --execute: seconds to wait for a refit after a deviation.")
    ] = 60.0,
) -> None:
    """Plan a task (`roar plan salad`: the seed's Figure 3.7); with --scene, replace missing objects via ROAR.

    `roar plan tower --objects a,b,c [--execute]`: the lowest single tower of
    the simulator's objects (names: `roar sim objects`) on ROAR's stack effects
    (observed, or predicted with p ≥ --threshold; tumbled-over is never
    planned), printed with the effect and confidence each step relies on;
    --execute builds it in the simulator, writes every observed effect back to
    ROAR and re-plans after a deviation. `roar seed` loads no stack effects:
    `roar sim run --objects a,b,c --actions stack` tries every ordered pair and
    stores it, and the learning loop (`roar worker`) predicts the pairs nobody
    tried.

    Affordance facts (cutObj(cucumber), cutWith(knife) ...) come from ROAR:
    observed, or predicted with probability > --threshold. The mapping of
    predicates to (action, role) is roar.predicate (`roar seed` loads the
    salad's). Missing objects are replaced through POST /v1/replacements: at
    --api, or at the running `roar api`, or (when none answers and no --api is
    given) by an API this command serves itself for its duration.
    """
    from roar.planning import affordances, monitor, pddl, search
    from roar.planning.adapters.database import DatabaseKnowledge
    from roar.planning.adapters.http import HttpReplacements

    if pddl_out is not None:  # before planning (and building a tower): a folder we cannot write is said first
        try:
            pddl_out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise fail(f"--pddl-out {pddl_out}: {exc.strerror or exc} (give a folder to write domain.pddl into)",
                       2) from exc  # fmt: skip
    if scenario == "tower":
        given = {"--scene": scene, "--domain": domain_file, "--problem": problem_file, "--api": api,
                 "--offline": offline or None}  # fmt: skip
        _tower(objects_spec, threshold, execute, seed, wait, validate, pddl_out, [k for k, v in given.items() if v])
        return
    if objects_spec is not None or execute:
        raise fail("--objects and --execute are for `roar plan tower`", 2)
    threshold = 0.9 if threshold is None else threshold
    domain, problem = _scenario(scenario, domain_file, problem_file)
    if offline and scene:
        raise fail("--offline plans with the problem file's own facts; replacing objects (--scene) asks ROAR", 2)
    settings = load_settings()
    if not offline:
        ensure_migrated(settings)
    conn = None if offline else dbconnect.connect(settings, "client")
    try:
        knowledge = None if conn is None else DatabaseKnowledge(conn)
        if knowledge is not None and not scene and not knowledge.cells():  # with --scene the monitor says so
            err.print("ROAR maps no planning predicate yet (roar.predicate is empty): run `roar seed`")
        facts_for = (lambda task: task) if knowledge is None else affordances.roar_facts(knowledge, domain, threshold)
        try:
            if knowledge is None or not scene:
                task = facts_for(problem)
                steps = search.plan(domain, task)
                show_plan(f"plan for {problem.name} ({len(steps)} steps)", steps)
            else:
                present = [s.strip().lower() for s in scene.split(",") if s.strip()]
                with _replacement_api(settings, api, catalog.database_identity(knowledge.conn)) as url:
                    report = monitor.monitor(domain, problem, present, knowledge, HttpReplacements(url), threshold,
                                             min_confidence)  # fmt: skip
                show_report(report)
                task = facts_for(_replaced(problem, report))
                steps = report.updated
        except (search.PlanningError, monitor.ReplacementError) as exc:
            raise fail(str(exc)) from exc
    finally:
        if conn is not None:
            conn.close()
    if pddl_out:
        (pddl_out / "domain.pddl").write_text(pddl.domain_pddl(domain, task))
        (pddl_out / "problem.pddl").write_text(pddl.problem_pddl(task))
        out.print(f"PDDL written to {shown(pddl_out)}/domain.pddl and problem.pddl")
    if validate:
        check = pddl.check_with_unified_planning(domain, task, steps)
        verdict = "valid" if check.valid else f"INVALID ({check.reason})"
        out.print(f"unified-planning sequential validator: {verdict}; pyperplan's plan: {check.external_length} steps "
                  f"(ours {len(steps)})")  # fmt: skip
        if not check.valid:
            raise typer.Exit(1)


MAX_TOWER_OBJECTS = 8


def _tower(spec, threshold, execute, seed, wait, validate, pddl_out, unused: list[str]) -> None:
    from roar.cli.tower import DEFAULT_THRESHOLD, tower_command
    from roar.sim.objects import UnknownObject
    from roar.towers import objects

    if unused:
        raise fail(f"{', '.join(unused)}: not for `roar plan tower` (it takes --objects, --threshold, --execute)", 2)
    if spec is None:
        raise fail("roar plan tower needs --objects, e.g. --objects cup-large,cup-small,ball-small,box-large "
                   "(see `roar sim objects`)", 2)  # fmt: skip
    try:
        names = [o.name for o in objects(spec)]
    except UnknownObject as exc:
        raise fail(str(exc), 2) from exc
    if len(names) < 2:
        raise fail("a tower needs at least two objects", 2)
    if len(names) > MAX_TOWER_OBJECTS:
        raise fail(f"roar plan tower plans at most {MAX_TOWER_OBJECTS} objects ({len(names)} given): the search "
                   "over stacking orders grows exponentially (8 objects about 3 s, 10 about 30 s)", 2)  # fmt: skip
    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        tower_command(settings, conn, names, DEFAULT_THRESHOLD if threshold is None else threshold, execute, seed,
                      wait, validate, pddl_out)  # fmt: skip


@contextmanager
def _replacement_api(settings, explicit: str | None, identity: str) -> Iterator[str]:
    """The API the monitor asks: the one named, else the running `roar api` of this database, else one served here.

    An explicit --api that does not answer stays an error (the monitor says
    so), and one serving another database is used with a warning: the user
    named it. A `roar api` found at the default address that serves another
    database (another ROAR_DATA_DIR or ROAR_DATABASE_URL) is not used: its
    answers would be about other knowledge than the facts the plan reads.
    """
    if explicit:
        served = _served_database(explicit)
        if served is not None and served != identity:
            err.print(f"warning: the API at {explicit} serves another database ({served}) than this command reads "
                      f"({identity}): replacements will come from its knowledge")  # fmt: skip
        yield explicit
        return
    default = f"http://{settings.api_host}:{settings.api_port}"
    served = _served_database(default)
    if served == identity:
        yield default
        return
    from roar.api.serve import serving

    with serving(settings) as url:
        why = "no `roar api` answers" if served is None else f"the `roar api` there serves another database ({served})"
        err.print(f"{why} at {default}: serving one for this command at {url}")
        yield url


def _served_database(url: str) -> str | None:
    """The database_id the API at ``url`` reports in /v1/health; None when nothing healthy answers there."""
    import httpx

    try:
        answer = httpx.get(f"{url}/v1/health", timeout=2.0)
        return str(answer.json().get("database_id", "unknown")) if answer.status_code < 500 else None
    except (httpx.HTTPError, ValueError, AttributeError):
        return None


def _replaced(problem: Problem, report) -> Problem:
    for r in report.replacements:
        problem = problem.renamed(r.missing, r.chosen)
    return problem


def show_report(report) -> None:
    show_plan(f"original plan ({len(report.original)} steps)", report.original)
    if not report.missing:
        out.print("every object of the plan is in the scene")
    for r in report.replacements:
        out.print(f"[bold]{shown(r.missing)}[/] is missing; it must afford {shown(', '.join(r.required))}")
        out.print(f"  ROAR: [bold]{shown(r.chosen)}[/] replaces it (p = {r.probability:.2f})")
        for e in r.evidence:
            role = e["role"] or "null"
            out.print(
                f"    {e['action']}/{role}: p = {e['p_true']:.2f} ({e['provenance']}, {e['source']})",
                highlight=False,
                markup=False,
            )
    if report.replacements:
        show_plan(f"updated plan ({len(report.updated)} steps)", report.updated)
    for repair in report.repairs:
        out.print(f"[red]step {repair.step} ({shown(repair.failed)}) failed at execution: {shown(repair.cause)}[/]",
                  highlight=False)  # fmt: skip
        if repair.replacement is not None:
            r = repair.replacement
            out.print(f"  ROAR: [bold]{shown(r.chosen)}[/] takes over from {shown(r.missing)} for "
                      f"{shown(', '.join(r.required))} (p = {r.probability:.2f})")  # fmt: skip
        show_plan(f"  repaired from the current state ({len(repair.repaired)} steps)", repair.repaired)
    run = report.execution
    if run.ok:
        out.print(f"executed {len(run.done)} steps: every precondition held, goal reached")
    elif run.failed_at is not None:
        unmet = ", ".join(f"K({lit})" for lit in run.unmet)
        out.print(f"[red]execution failed at step {run.failed_at + 1} ({shown(run.failed)}): {shown(unmet)}[/]")
    else:
        out.print("[red]the plan ran but the goal is not reached[/]")
