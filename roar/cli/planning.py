"""What ``roar plan salad`` (or a scenario of your own) does once its options are read.

Kept apart from :mod:`roar.cli.plan`, whose command signatures ``--help``
reads without importing the planner, the database driver or an HTTP client.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from roar.cli.common import ensure_migrated, err, fail, load_settings, out, shown
from roar.cli.plan import _writable, show_plan
from roar.db import connect as dbconnect
from roar.lexicon import close_names as lexicon_close_names
from roar.planning.model import Domain, Problem
from roar.seeding import SCENARIOS


@dataclass(frozen=True)
class PlanOptions:
    scene: str | None
    domain_file: Path | None
    problem_file: Path | None
    api: str | None
    threshold: float
    min_confidence: float
    offline: bool
    validate: bool
    pddl_out: Path | None


def _scenario(name: str, domain: Path | None, problem: Path | None) -> tuple[Domain, Problem]:
    from roar.planning.language import PlanningSyntaxError, load_domain, load_problem

    shipped = sorted(p.stem for p in SCENARIOS.glob("*.problem"))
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


def plan_scenario(name: str, options: PlanOptions) -> None:
    """Plan the scenario; with a scene, run the monitor (replacement through ROAR, re-plan, execute)."""
    from roar.planning import affordances, monitor, search
    from roar.planning.adapters.database import DatabaseKnowledge

    _writable(options.pddl_out)
    domain, problem = _scenario(name, options.domain_file, options.problem_file)
    if options.offline and options.scene:
        raise fail("--offline plans with the problem file's own facts; replacing objects (--scene) asks ROAR", 2)
    settings = load_settings()
    if not options.offline:
        ensure_migrated(settings)
    conn = None if options.offline else dbconnect.connect(settings, "client")
    try:
        knowledge = None if conn is None else DatabaseKnowledge(conn)
        if knowledge is not None and not options.scene and not knowledge.cells():  # with --scene the monitor says so
            err.print("ROAR maps no planning predicate yet (roar.predicate is empty): run `roar seed`")
        facts_for = (lambda task: task) if knowledge is None else affordances.roar_facts(
            knowledge, domain, options.threshold)  # fmt: skip
        try:
            if knowledge is None or not options.scene:
                task = facts_for(problem)
                steps = search.plan(domain, task)
                show_plan(f"plan for {problem.name} ({len(steps)} steps)", steps)
            else:
                assert conn is not None
                present = _scene(options.scene, conn, settings)
                report = monitor.monitor(domain, problem, present, knowledge, _replacements(conn, options.api),
                                         options.threshold, options.min_confidence)  # fmt: skip
                show_report(report)
                task = facts_for(_replaced(problem, report))
                steps = report.updated
        except (search.PlanningError, monitor.ReplacementError) as exc:
            raise fail(str(exc)) from exc
    finally:
        if conn is not None:
            conn.close()
    _pddl_and_validation(domain, task, steps, options)


def _scene(spec: str, conn: Any, settings: Any) -> list[str]:
    """The scene's objects, cleaned; a name ROAR does not know gets a did-you-mean: the stored names that are
    its WordNet synonyms (a courgette is a zucchini), then the stored names spelled alike."""
    from roar.db import catalog

    present = [s.strip().lower() for s in spec.split(",") if s.strip()]
    known = sorted(catalog.ReplacementReads(conn).known_objects())
    conn.rollback()
    unknown = [name for name in present if name not in set(known)]
    if unknown:
        words = _lexicon(settings)
        for name in unknown:
            close = lexicon_close_names(name, known, words)
            if close and words is not None and not words.senses(name):
                # neither stored nor an English noun, and spelled like a stored name: a typo, whatever follows
                raise fail(f"unknown object {name!r} in --scene: did you mean {' or '.join(close)}? (neither ROAR "
                           "nor WordNet knows the word)")  # fmt: skip
            if close:
                err.print(f"note: ROAR knows nothing of {name!r} in --scene; did you mean {' or '.join(close)}?",
                          markup=False, highlight=False)  # fmt: skip
    return present


def _lexicon(settings: Any) -> Any:
    """WordNet, if this machine has it: a did-you-mean without it still offers the names spelled alike."""
    from roar import lexicon

    try:
        return lexicon.Lexicon(lexicon.locate(settings.wordnet_dir, settings.cache_dir))
    except lexicon.WordNetMissing:
        return None


def _replacements(conn: Any, api: str | None) -> Any:
    """The replacement service: this database's, in-process, or a remote ROAR's REST API when --api names one."""
    if api:
        from roar.db import catalog
        from roar.planning.adapters.http import HttpReplacements, served_database

        served, here = served_database(api), catalog.database_identity(conn)
        conn.rollback()
        if served is not None and served != here:
            err.print(f"warning: the API at {api} serves another database ({served}) than this command reads "
                      f"({here}): replacements will come from its knowledge", markup=False)  # fmt: skip
        return HttpReplacements(api)
    from roar.planning.adapters.database import DatabaseReplacements

    return DatabaseReplacements(conn)


def _pddl_and_validation(domain: Domain, task: Problem, steps: list, options: PlanOptions) -> None:
    import typer

    from roar.planning import pddl

    if options.pddl_out:
        (options.pddl_out / "domain.pddl").write_text(pddl.domain_pddl(domain, task))
        (options.pddl_out / "problem.pddl").write_text(pddl.problem_pddl(task))
        out.print(f"PDDL written to {shown(options.pddl_out)}/domain.pddl and problem.pddl")
    if options.validate:
        check = pddl.check_with_unified_planning(domain, task, steps)
        verdict = "valid" if check.valid else f"INVALID ({check.reason})"
        out.print(f"unified-planning sequential validator: {verdict}; pyperplan's plan: {check.external_length} steps "
                  f"(ours {len(steps)})")  # fmt: skip
        if not check.valid:
            raise typer.Exit(1)


def _replaced(problem: Problem, report: Any) -> Problem:
    for r in report.replacements:
        problem = problem.renamed(r.missing, r.chosen)
    return problem


def show_report(report: Any) -> None:
    show_plan(f"original plan ({len(report.original)} steps)", report.original)
    if not report.missing:
        out.print("every object of the plan is in the scene")
    for r in report.replacements:
        out.print(f"[bold]{shown(r.missing)}[/] is missing; it must afford {shown(', '.join(r.required))}")
        out.print(f"  ROAR: [bold]{shown(r.chosen)}[/] replaces it (p = {r.probability:.2f})")
        for e in r.evidence:
            role = e["role"] or "null"
            out.print(f"    {e['action']}/{role}: p = {e['p_true']:.2f} ({e['provenance']}, {e['source']})",
                      highlight=False, markup=False)  # fmt: skip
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
