"""``roar plan tower``: the lowest tower of the simulator's objects on ROAR's stack effects, optionally executed.

Planning reads ROAR (observed effects, predictions at ``--threshold`` or
above): a release onto a tower of two or more objects from its context
(roar.tower_context: observed there, else the context learner's calibrated
guess) where ROAR has one, from its pair elsewhere, each step saying which;
``--execute`` builds the tower in the simulator, step by step,
monitored: every observed effect is written back (roar.interaction, source
sim, and its account in roar.execution_step), and after a deviation the
command waits for the learning loop (a `roar worker`, or the one it runs
in this process for its duration) and re-plans from the tower as it stands.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import psycopg

from roar.cli.common import err, fail, out
from roar.planning.ports import Freshness
from roar.planning.tower_monitor import ExecutedStep, TowerRun
from roar.planning.towers import TowerPlan
from roar.settings import Settings


def run_tower(
    settings: Settings,
    conn: psycopg.Connection,
    names: list[str],
    threshold: float,
    execute: bool,
    seed: int,
    wait: float,
    validate: bool,
    pddl_out: Path | None,
    recover: bool = False,
) -> None:
    from roar.planning import pddl
    from roar.planning.adapters.database import DatabaseContext, DatabaseEffects, DatabaseFreshness, DatabaseWriteBack
    from roar.planning.context import context_planner
    from roar.planning.search import PlanningError
    from roar.planning.tower_monitor import build_tower
    from roar.planning.towers import Stack, tower_domain
    from roar.towers import SimTowerWorld

    domain = tower_domain()
    effects = DatabaseEffects(conn)
    if not effects.stack_effects(names):
        raise fail(f"ROAR knows no stack effect among {', '.join(names)}: try some pairs first (roar sim run "
                   f"--objects {','.join(names)} --actions stack), then `roar worker --once`")  # fmt: skip
    # context effects (roar.tower_context, observed or learned) where they exist, pair effects elsewhere; with no
    # context at all, the pair planner's PDDL search as before
    planner = context_planner(effects, DatabaseContext(conn), threshold, domain)
    if not execute:
        try:
            plan = planner(names, Stack())
        except PlanningError as exc:  # the same next step as --execute's, for the objects nothing is known of
            raise fail(str(exc) + _without_data(effects, names, names)) from exc
        show_tower_plan(plan, "tower plan", held_out_for(conn))
        runs = [plan]
    else:
        write_back = DatabaseWriteBack(conn)
        try:
            with LearningLoop(settings, DatabaseFreshness(conn, ["roar.interaction"])) as freshness:
                run = build_tower(names, planner, SimTowerWorld(seed), write_back, freshness, wait,
                                  observer=Narrator(held_out_for(conn)), recover=recover)  # fmt: skip
        except KeyboardInterrupt:  # each step was committed as it was observed: say what is kept
            raise fail(f"interrupted: the {write_back.steps} step(s) executed so far are stored (execution "
                       f"{write_back.execution}); the step under way, if any, was not", 130) from None  # fmt: skip
        show_summary(run, str(write_back.execution))
        runs = run.plans
    if (pddl_out or validate) and runs and runs[0].task is not None:
        first = runs[0]
        assert first.task is not None
        if pddl_out:
            (pddl_out / "domain.pddl").write_text(pddl.domain_pddl(domain, first.task))
            (pddl_out / "problem.pddl").write_text(pddl.problem_pddl(first.task))
            out.print(f"PDDL of the first plan's task written to {pddl_out}/domain.pddl and problem.pddl")
        if validate:
            check = pddl.check_with_unified_planning(domain, first.task, [s.step for s in first.steps])
            verdict = "valid" if check.valid else f"INVALID ({check.reason})"
            out.print(f"unified-planning sequential validator: {verdict}; pyperplan's plan: {check.external_length} "
                      f"steps (ours {len(first.steps)})")  # fmt: skip
            if not check.valid:
                raise fail("the plan does not validate", 1)
    if execute and not run.complete:
        raise fail(f"the tower is incomplete: {', '.join(run.left_out)} left out ({run.stopped})"
                   + _without_data(effects, names, run.left_out))  # fmt: skip


def _without_data(effects: Any, names: list[str], left_out: list[str]) -> str:
    """Which of the left-out objects ROAR has no stack effect for at all (observed or predicted), and what to do."""
    known = effects.stack_effects(names)
    bare = [o for o in left_out if not any(o in pair for pair in known)]
    if not bare:
        return ""
    return (
        f"; ROAR has no stack effect of {', '.join(bare)} with any other object: try its pairs (roar sim run "
        f"--objects {','.join(names)} --actions stack), then `roar worker --once`"
    )


HeldOut = Callable[[float], str | None]  # a predicted fact's confidence → how often held-out cells there were right


def show_tower_plan(plan: TowerPlan, title: str, held_out: HeldOut | None = None) -> None:
    relaxed = f"; no plan at H = {', '.join(map(str, plan.relaxed))}" if plan.relaxed else ""
    out.print(f"[bold]{title}[/]: {len(plan.steps)} objects, {plan.levels} level(s) high{relaxed}")
    for k, step in enumerate(plan.steps, 1):
        rests = ""
        if held_out is not None and step.fact is not None and step.fact.provenance == "predicted":
            rests = f"  [{held_out(step.fact.confidence) or 'no held-out cells at that confidence'}]"
        out.print(f"  {k}. {step.step}  {step.reliance()}{rests}  → {step.levels} level(s)", highlight=False,
                  markup=False)  # fmt: skip


def held_out_for(conn: psycopg.Connection) -> HeldOut:
    """The held-out accuracy of the stack matrix's latest run at a confidence (roar.db.catalog.held_out_at)."""
    from roar.db import catalog

    return lambda confidence: catalog.held_out_at(conn, "roar.interaction", "stack", confidence)


class Narrator:
    """Prints the monitor's plans and steps as they come (a refit between them may take seconds)."""

    def __init__(self, held_out: HeldOut | None = None) -> None:
        self.plans = 0
        self.held_out = held_out

    def __call__(self, event: TowerPlan | ExecutedStep) -> None:
        if isinstance(event, TowerPlan):
            self.plans += 1
            title = "plan" if self.plans == 1 else f"re-plan {self.plans - 1}, from the tower as it stands"
            show_tower_plan(event, title, self.held_out)
        else:
            show_step(event)


def show_step(event: ExecutedStep) -> None:
    expected = "lifted-off (taking the top off again)" if event.removal else event.planned.reliance()
    below = event.planned.below
    if event.deviated:
        verdict = "[red]deviation[/]"
    elif below is not None and event.onto != below:
        # the planned effect, on another object (an object nested below, a rim): the tower's levels are the planned
        # ones and the monitor goes on, so this is said, not counted as a deviation
        verdict = (f"[yellow]landed on {event.onto or 'the table'}, not on {below}: the planned effect and "
                   "levels, so the plan goes on[/]")  # fmt: skip
    else:
        verdict = "as planned"
    onto = f" with {event.onto}" if event.onto else ""
    out.print(f"  step {event.number}: {event.planned.step}: expected {expected}; observed {event.outcome}{onto} "
              f"({verdict}); tower {event.levels} level(s), {100 * event.height:.1f} cm", highlight=False)  # fmt: skip
    if event.fresh is not None:
        learned = (f"the learner refitted in {event.waited:.1f} s" if event.fresh else
                   f"no refit within {event.waited:.0f} s (--wait; refits need a running `roar worker`); "
                   "re-planning on the knowledge as it is")  # fmt: skip
        out.print(f"    stored in ROAR (source sim); {learned}")


def show_summary(run: TowerRun, execution: str) -> None:
    out.print(f"[bold]tower[/]: {len(run.stack.objects)} of {len(run.objects)} objects, {run.stack.levels} level(s), "
              f"{100 * run.height:.1f} cm; {run.replans} re-plan(s), {run.failures} tumble(s) undone")  # fmt: skip
    if run.steps:
        out.print(f"  {len(run.steps)} executed step(s) written back: SELECT * FROM roar.execution_step "
                  f"WHERE execution = '{execution}';")  # fmt: skip


class LearningLoop:
    """Freshness with the learning loop run in a thread of this process, started at the first wait.

    Workers coordinate through PostgreSQL claims alone, so this one and any
    `roar worker` already running share the work; the monitor waits for
    whichever refits first. A tower built as planned never waits, and never
    pays for starting the learners.
    """

    def __init__(self, settings: Settings, fresh: Freshness) -> None:
        self.settings = settings
        self.fresh = fresh
        self.stopping = threading.Event()
        self.thread: threading.Thread | None = None

    def __enter__(self) -> LearningLoop:
        return self

    def wait(self, timeout: float) -> bool:
        if self.thread is None:
            from roar.worker.loop import Worker

            worker = Worker(self.settings, stopping=self.stopping)
            self.thread = threading.Thread(target=worker.run, name="roar-learning-loop", daemon=True)
            self.thread.start()
        return self.fresh.wait(timeout)

    def __exit__(self, *exc: object) -> None:
        self.stopping.set()
        if self.thread is not None:
            self.thread.join(timeout=60)
            if self.thread.is_alive():
                err.print("the learning loop is still finishing a refit; leaving it to the process's exit")


def tower_figure(run: TowerRun, picture: np.ndarray | None, out: Path) -> None:
    """Expected against observed effect per executed step, beside a picture of the tower as built."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from roar.reports import EFFECT_COLOURS

    rows = max(len(run.steps), 1)
    figure, (grid, photo) = plt.subplots(1, 2, figsize=(11, 1.2 + 0.55 * rows), width_ratios=(1.5, 1))
    for y, step in enumerate(run.steps):
        fact = step.planned.fact
        cells = [(step.expected or "nothing expected", f"{fact.provenance}, p = {fact.confidence:.2f}" if fact else ""),
                 (step.outcome, f"with {step.onto}" if step.onto else "")]  # fmt: skip
        for x, (effect, note) in enumerate(cells):
            grid.add_patch(plt.Rectangle((x, y), 0.96, 0.9, color=EFFECT_COLOURS.get(effect, "#ffffff")))
            grid.text(x + 0.48, y + 0.45, f"{effect}\n{note}".strip(), ha="center", va="center", fontsize=7)
        mark = "  ✗ deviation" if step.deviated else ""
        grid.text(-0.05, y + 0.45, f"{step.number}. {step.planned.step}{mark}", ha="right", va="center", fontsize=7)
    grid.set_xlim(-1.6, 2)
    grid.set_ylim(rows, -0.2)
    grid.set_xticks([0.48, 1.48], ["expected (the plan)", "observed (the simulator)"])
    grid.xaxis.tick_top()
    grid.set_yticks([])
    for side in grid.spines.values():
        side.set_visible(False)
    planned = run.plans[0].levels if run.plans else 0
    grid.set_title(f"planned {planned} level(s); built {run.stack.levels} level(s), {100 * run.height:.1f} cm; "
                   f"{run.replans} re-plan(s)", fontsize=9, pad=22)  # fmt: skip
    photo.axis("off")
    if picture is not None:
        photo.imshow(picture)
        photo.set_title(", ".join(run.stack.objects), fontsize=8)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=100)
    plt.close(figure)
