"""``roar plan``: the salad (or any scenario) with replacement through ROAR, and towers on stack effects.

``roar plan salad`` and ``roar plan tower`` are two commands with their own
options (and their own ``--help``); any other NAME is a scenario of your own,
``roar plan NAME --domain D --problem P`` (:class:`PlanGroup` sends it to the
hidden ``scenario`` command, which takes the salad's options).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from typer import _click as click  # typer vendors click: its groups take its own Context and HelpFormatter

from roar.cli.common import ensure_migrated, err, fail, load_settings, out, shown
from roar.cli.groups import FullHelpGroup


class PlanGroup(FullHelpGroup):
    """``salad`` and ``tower`` by name; any other NAME goes to the hidden ``scenario`` command."""

    def resolve_command(
        self, ctx: click.Context, args: list[str]
    ) -> tuple[str | None, click.Command | None, list[str]]:
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            return "scenario", self.commands["scenario"], args
        return super().resolve_command(ctx, args)


plan_app = typer.Typer(
    cls=PlanGroup,
    rich_markup_mode=None,
    no_args_is_help=True,
    help=(
        "Plan with ROAR's knowledge: the salad, replacing missing objects, or a tower.\n\n"
        "`roar plan salad [--scene a,b,c]`: the seed's Figure 3.7, replacing objects missing from the scene by "
        "the ones ROAR finds can stand in. `roar plan tower --objects a,b,c [--execute]`: the lowest tower on "
        "ROAR's stack effects. `roar plan NAME --domain D --problem P`: a scenario of your own."
    ),
)

SceneOption = Annotated[
    str | None, typer.Option("--scene", help="Comma-separated objects present; missing ones are replaced.")
]
DomainOption = Annotated[Path | None, typer.Option("--domain", help="Domain file in PKS notation.")]
ProblemOption = Annotated[Path | None, typer.Option("--problem", help="Problem file.")]
ApiOption = Annotated[
    str | None,
    typer.Option(
        "--api",
        help="Ask a remote ROAR's REST API (base URL) for replacements. Default: ask this database directly, "
        "with the same ranking as POST /v1/replacements.",
    ),
]
AffordanceThreshold = Annotated[
    float, typer.Option("--threshold", min=0.5, max=1.0, help="A predicted affordance is a fact when p > this.")
]
MinConfidence = Annotated[
    float,
    typer.Option("--min-confidence", min=0.0, max=1.0, help="Least probability that a replacement affords it all."),
]
OfflineOption = Annotated[bool, typer.Option("--offline", help="Use the problem file's own affordance facts only.")]
ValidateOption = Annotated[
    bool, typer.Option("--validate", help="Check the plan with unified-planning and compare with pyperplan.")
]
PddlOption = Annotated[Path | None, typer.Option("--pddl-out", help="Also write domain.pddl/problem.pddl here.")]


@plan_app.command("salad")
def salad_command(
    scene: SceneOption = None,
    domain_file: DomainOption = None,
    problem_file: ProblemOption = None,
    api: ApiOption = None,
    threshold: AffordanceThreshold = 0.9,
    min_confidence: MinConfidence = 0.5,
    offline: OfflineOption = False,
    validate: ValidateOption = False,
    pddl_out: PddlOption = None,
) -> None:
    """The salad of the seed's Figure 3.7; with --scene, objects missing from it are replaced through ROAR.

    Affordance facts (cutObj(cucumber), cutWith(knife) ...) come from ROAR:
    observed, or predicted with probability > --threshold, each step saying
    which. The mapping of predicates to (action, role) is roar.predicate
    (`roar seed` loads the salad's). A missing object's replacement is ranked
    by ROAR's replacement service on this database (or at --api).
    """
    from roar.cli.planning import PlanOptions, plan_scenario

    plan_scenario("salad", PlanOptions(scene, domain_file, problem_file, api, threshold, min_confidence, offline,
                                       validate, pddl_out))  # fmt: skip


@plan_app.command("scenario", hidden=True)
def scenario_command(
    name: Annotated[str, typer.Argument(help="The scenario's name (with --domain and --problem).")],
    scene: SceneOption = None,
    domain_file: DomainOption = None,
    problem_file: ProblemOption = None,
    api: ApiOption = None,
    threshold: AffordanceThreshold = 0.9,
    min_confidence: MinConfidence = 0.5,
    offline: OfflineOption = False,
    validate: ValidateOption = False,
    pddl_out: PddlOption = None,
) -> None:
    """A scenario of your own: `roar plan NAME --domain D --problem P` (the salad's options)."""
    from roar.cli.planning import PlanOptions, plan_scenario

    plan_scenario(name, PlanOptions(scene, domain_file, problem_file, api, threshold, min_confidence, offline,
                                    validate, pddl_out))  # fmt: skip


MAX_TOWER_OBJECTS = 8


@plan_app.command("tower")
def tower_command(
    objects_spec: Annotated[
        str | None, typer.Option("--objects", help="The simulator's objects to stack (see `roar sim objects`).")
    ] = None,
    threshold: Annotated[
        float, typer.Option("--threshold", min=0.5, max=1.0, help="A predicted stack effect is used when p ≥ this.")
    ] = 0.5,
    execute: Annotated[
        bool, typer.Option("--execute", help="Build it in the simulator, monitored, re-planning on deviations.")
    ] = False,
    seed: Annotated[int, typer.Option("--seed", help="--execute: the simulator's random seed.")] = 0,
    wait: Annotated[
        float, typer.Option("--wait", min=0.0, help="--execute: seconds to wait for a refit after a deviation.")
    ] = 60.0,
    validate: ValidateOption = False,
    pddl_out: PddlOption = None,
    recover: Annotated[
        bool, typer.Option("--recover", help="--execute: take a step that raised the tower above its plan off again.")
    ] = False,
) -> None:
    """The lowest single tower of the simulator's objects on ROAR's stack effects; --execute builds it.

    Stack effects are observed, or predicted with p ≥ --threshold
    (tumbled-over is never planned); a release onto a tower of two or
    more objects uses its context effect (what such releases did in
    executed towers) where ROAR has one; each step prints the effect,
    its basis (pair or context) and the confidence it relies on. --execute builds the tower in the simulator,
    writes every observed effect back to ROAR and re-plans after a
    deviation. `roar seed` loads no stack effects: `roar sim run --objects
    a,b,c --actions stack` tries every ordered pair and stores it, and the
    learning loop (`roar worker`) predicts the pairs nobody tried.
    """
    from roar.cli.tower import run_tower
    from roar.db import connect as dbconnect
    from roar.sim.objects import UnknownObject
    from roar.towers import objects

    _writable(pddl_out)
    if objects_spec is None:
        raise fail("roar plan tower needs --objects, e.g. --objects cup-large,cup-small,ball-small,box-large "
                   "(see `roar sim objects`)", 2)  # fmt: skip
    try:
        names = [o.name for o in objects(objects_spec)]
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
        run_tower(settings, conn, names, threshold, execute, seed, wait, validate, pddl_out, recover)


def _writable(pddl_out: Path | None) -> None:
    """Before planning (and building a tower): a folder we cannot write is said first."""
    if pddl_out is None:
        return
    try:
        pddl_out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise fail(f"--pddl-out {pddl_out}: {exc.strerror or exc} (give a folder to write domain.pddl into)",
                   2) from exc  # fmt: skip


def show_plan(title: str, steps: list[Any]) -> None:
    out.print(f"[bold]{shown(title)}[/]")
    for step in steps:
        out.print(f"  {step}", highlight=False, markup=False)  # a problem file's names


__all__ = ["err", "plan_app", "show_plan"]
