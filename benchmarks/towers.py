"""Towers planned on ROAR's predicted stack effects, built in the simulator, monitored, and fed back.

    python -m benchmarks.towers --issue 17 [--sets 50] [--budget 0.10] [--threshold 0.5] [--workers 2] [--record]

(Without ``--issue 17`` it runs issue 27's comparison, :mod:`benchmarks.tower_context`.)

* ROAR's knowledge: a random ``--budget`` share of all ordered stack pairs of
  the simulator's 83 objects, tried in the simulator and stored (source sim),
  with every object's perception features; the learning loop fills the rest.
* ``--sets`` random sets of 4–6 objects from the catalogue. Each is built by
  the same monitored executor (roar.planning.tower_monitor: execute, compare,
  write back, re-plan) in the same simulated world, with four planners:
  ``roar`` (observed effects and predictions with p ≥ --threshold), ``observed``
  (observed effects only: a pair ROAR has not seen is not planned), ``oracle``
  (every pair of the set tried first: the upper bound) and ``random`` (a random
  order, expecting nothing).
* Reported per planner: the share of sets whose tower holds every object at no
  more than the oracle's planned minimal height (levels: the issue's target),
  the share that do as well as the oracle's own executed tower (complete, and
  no higher, over the sets where the oracle's tower is complete: pair effects
  need not compose in a tower, so the oracle's plan is not always what its
  execution builds), the mean re-plans, tumbles (releases that failed, undone)
  and deviations per tower.
* Then a second pass over the same sets, after the first pass's write-back
  has been learned: ``roar`` and ``observed`` learn from their own use, each in
  its own copy of the knowledge; ``oracle`` and ``random`` do not learn.

The learning loop runs in this process (a worker thread, started at the
first deviation, as `roar plan tower --execute` runs it) on the ``roar``
planner's database, and the monitor waits for it after each deviation before
it re-plans. The ``observed`` planner never waits: a refit changes only
predictions, which it does not read.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psycopg
from psycopg import sql

from benchmarks import tower_context
from benchmarks.common import record, stamp, table
from roar.cli.tower import LearningLoop
from roar.db import embedded, migrate
from roar.db.connect import connect
from roar.db.importer import import_records
from roar.planning.adapters.database import DatabaseEffects, DatabaseFreshness, DatabaseWriteBack
from roar.planning.adapters.memory import MemoryEffects, MemoryWriteBack, NoWait
from roar.planning.ports import EffectAnswer, Freshness, WriteBack
from roar.planning.search import PlanningError
from roar.planning.tower_monitor import Planner, TowerRun, build_tower, knowledge_planner, random_planner
from roar.planning.towers import Stack, plan_tower, plannable, tower_domain
from roar.settings import Settings
from roar.sim import dataset
from roar.sim.objects import BY_NAME, LIBRARY
from roar.towers import SimTowerWorld

PLANNERS = ("roar", "observed", "oracle", "random")
LEARNING = ("roar", "observed")  # the planners whose knowledge grows with their own use
WAIT = 300.0  # s: the first refit after the knowledge is loaded selects a learner, and may take a while


@dataclass
class Outcome:
    """One tower built by one planner: what the benchmark counts."""

    reached: bool  # every object in, no higher than the oracle's plan
    complete: bool
    unplanned: bool  # no plan from the start: nothing was built
    levels: int
    height: float
    replans: int
    tumbles: int
    deviations: int


def percent(part: int, whole: int) -> str:
    return f"{100 * part / max(whole, 1):.0f} %"


@dataclass
class Tally:
    outcomes: list[Outcome] = field(default_factory=list)
    seconds: float = 0.0

    def row(self, name: str, run: str, feasible: int, oracle: Sequence[Outcome]) -> list[str]:
        o = self.outcomes
        complete = [x for x in o if x.complete]
        levels = f"{np.mean([x.levels for x in complete]):.2f}" if complete else "—"
        built = [(x, ref) for x, ref in zip(o, oracle, strict=True) if ref.complete]
        matched = sum(x.complete and x.levels <= ref.levels for x, ref in built)
        return [name, run, percent(sum(x.reached for x in o), feasible), percent(matched, len(built)),
                percent(len(complete), len(o)), percent(sum(x.unplanned for x in o), len(o)),
                f"{np.mean([x.replans for x in o]):.2f}", f"{np.mean([x.tumbles for x in o]):.2f}",
                f"{np.mean([x.deviations for x in o]):.2f}", levels, f"{self.seconds:.0f} s"]  # fmt: skip


def server(tmp: Path) -> tuple[Settings, str]:
    settings = Settings(data_dir=tmp, database_url=None, database_name="towers_knowledge")
    url = embedded.start(settings)
    migrate.upgrade(url)
    return settings, url


def clone(url: str, name: str) -> str:
    """A copy of the knowledge database (CREATE DATABASE ... TEMPLATE): each learning planner gets its own."""
    maintenance = url.replace("/towers_knowledge?", "/postgres?")
    with psycopg.connect(maintenance, autocommit=True) as conn:
        conn.execute(sql.SQL("CREATE DATABASE {} TEMPLATE towers_knowledge").format(sql.Identifier(name)))
    return url.replace("/towers_knowledge?", f"/{name}?")


def knowledge(settings: Settings, budget: float, workers: int) -> int:
    """Try ``budget`` of all ordered pairs of the catalogue, store them and the features, let ROAR learn."""
    pairs = list(itertools.permutations(LIBRARY, 2))
    chosen = np.random.default_rng(0).choice(len(pairs), size=round(budget * len(pairs)), replace=False)
    tasks = [dataset.Task("stack", pairs[i][1].name, pairs[i][0].name) for i in sorted(chosen)]
    trials = list(dataset.simulate(tasks, seed=0, workers=workers))
    seen = dataset.observe_all(LIBRARY, seed=0, workers=workers)
    features = [{"object": name, "feature": f, "value": v} for name, values in seen for f, v in values.items()]
    with connect(settings, "client") as conn:
        import_records(conn, [t.row() for t in trials], "interaction", "sim")
        import_records(conn, features, "object_feature", "sim")
        with LearningLoop(settings, DatabaseFreshness(conn, ["roar.interaction"])) as loop:
            if not loop.wait(WAIT):
                raise RuntimeError("the learning loop did not fill the stack matrix in time")
    return len(trials)


def sets(n: int, seed: int = 1) -> list[list[str]]:
    rng = np.random.default_rng(seed)
    names = [o.name for o in LIBRARY]
    return [[str(o) for o in rng.choice(names, size=int(rng.integers(4, 7)), replace=False)] for _ in range(n)]


def pair_trials(objects: Sequence[str], workers: int) -> dict[tuple[str, str], str]:
    tasks = dataset.plan_tasks([BY_NAME[o] for o in objects], ["stack"])
    return {t.pair: t.effect for t in dataset.simulate(tasks, seed=0, workers=workers)}


def oracle_height(objects: Sequence[str], truth: dict[tuple[str, str], str]) -> int | None:
    answers = {pair: EffectAnswer(effect, 1.0, "observed") for pair, effect in truth.items()}
    try:
        return plan_tower(tower_domain(), objects, plannable(answers, 1.0), Stack()).levels
    except PlanningError:
        return None


def outcome(run: TowerRun, oracle: int | None) -> Outcome:
    return Outcome(
        reached=oracle is not None and run.complete and run.stack.levels <= oracle,
        complete=run.complete,
        unplanned=not run.plans,
        levels=run.stack.levels,
        height=run.height,
        replans=run.replans,
        tumbles=run.failures,
        deviations=sum(s.deviated for s in run.steps),
    )


Setup = Callable[[int, list[str]], tuple[Planner, WriteBack, Freshness]]


def run_pass(name: str, towers: list[list[str]], oracle: list[int | None], setup: Setup, tally: Tally) -> None:
    started = time.perf_counter()
    for k, objects in enumerate(towers):
        planner, write_back, freshness = setup(k, objects)
        run = build_tower(objects, planner, SimTowerWorld(seed=k), write_back, freshness, WAIT)
        tally.outcomes.append(outcome(run, oracle[k]))
    tally.seconds = time.perf_counter() - started
    reached = sum(o.reached for o in tally.outcomes)
    print(f"  {name}: the oracle's height in {reached} of {len(towers)} sets ({tally.seconds:.0f} s)", flush=True)


def main() -> None:
    """Issue 27's comparison (benchmarks.tower_context) by default; ``--issue 17`` runs this module's own."""
    chooser = argparse.ArgumentParser(add_help=False)
    chooser.add_argument("--issue", choices=("17", "27"), default="27")
    chosen, rest = chooser.parse_known_args()
    if chosen.issue == "27":
        tower_context.main(rest)
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--issue", choices=("17", "27"), default="27", help="27: towers that compose (the default)")
    parser.add_argument("--sets", type=int, default=50)
    parser.add_argument("--budget", type=float, default=0.10, help="share of all ordered pairs tried first")
    parser.add_argument("--threshold", type=float, default=0.5, help="a predicted effect is planned when p ≥ this")
    parser.add_argument("--workers", type=int, default=2, help="simulator processes for the pair trials")
    parser.add_argument("--record", action="store_true")
    args = parser.parse_args()
    started = time.perf_counter()
    domain = tower_domain()
    towers = sets(args.sets)
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as stack:
        settings, url = server(Path(tmp))
        stack.callback(embedded.stop, settings)
        tried = knowledge(settings, args.budget, args.workers)
        print(f"knowledge: {tried} of {83 * 82} ordered pairs tried, the rest predicted "
              f"({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
        truths = [pair_trials(objects, args.workers) for objects in towers]
        oracle = [oracle_height(objects, truth) for objects, truth in zip(towers, truths, strict=True)]
        feasible = sum(h is not None for h in oracle)
        databases = {name: Settings(database_url=clone(url, f"towers_{name}"), data_dir=Path(tmp)) for name in LEARNING}
        conns = {name: stack.enter_context(connect(s, "client")) for name, s in databases.items()}
        fresh = DatabaseFreshness(conns["roar"], ["roar.interaction"])
        loop = stack.enter_context(LearningLoop(databases["roar"], fresh))

        def learning(name: str) -> Setup:
            conn = conns[name]
            fresh: Freshness = loop if name == "roar" else NoWait()

            def setup(k: int, objects: list[str]) -> tuple[Planner, WriteBack, Freshness]:
                planner = knowledge_planner(domain, DatabaseEffects(conn), args.threshold, observed_only=name != "roar")
                return planner, DatabaseWriteBack(conn), fresh

            return setup

        def oracle_setup(k: int, objects: list[str]) -> tuple[Planner, WriteBack, Freshness]:
            """Every pair of the set tried first; what the tower shows is learned too, as the others learn it."""
            effects = MemoryEffects({pair: EffectAnswer(e, 1.0, "observed") for pair, e in truths[k].items()})
            return knowledge_planner(domain, effects, 1.0), MemoryWriteBack(effects), NoWait()

        def random_setup(k: int, objects: list[str]) -> tuple[Planner, WriteBack, Freshness]:
            return random_planner(np.random.default_rng(k)), MemoryWriteBack(), NoWait()

        setups = {"roar": learning("roar"), "observed": learning("observed"), "oracle": oracle_setup,
                  "random": random_setup}  # fmt: skip
        tallies: dict[tuple[str, int], Tally] = {}
        for run in (1, 2):
            print(f"pass {run}", flush=True)
            if run == 2 and not loop.wait(WAIT):
                raise RuntimeError("the learning loop did not take the first pass's write-back in")
            for name in PLANNERS if run == 1 else LEARNING:
                tallies[(name, run)] = Tally()
                run_pass(name, towers, oracle, setups[name], tallies[(name, run)])
        learned = refits(conns["roar"])
    header = ["planner", "pass", "reached the oracle's planned height", "as good as the oracle's tower",
              "complete towers", "no plan at the start", "re-plans / tower", "tumbles / tower", "deviations / tower",
              "levels (complete towers)", "time"]  # fmt: skip
    built = tallies[("oracle", 1)].outcomes
    results = table(header, [t.row(name, str(run), feasible, built) for (name, run), t in tallies.items()])
    print(results)
    verdicts = targets(tallies, feasible)
    print(verdicts)
    elapsed = time.perf_counter() - started
    print(f"{learned}; total {elapsed / 60:.1f} min")
    if args.record:
        command = (f"python -m benchmarks.towers --issue 17 --sets {args.sets} --budget {args.budget} --threshold "
                   f"{args.threshold} --workers {args.workers} --record")  # fmt: skip
        built_complete = sum(x.complete for x in built)
        heights = np.bincount([h for h in oracle if h is not None]).tolist()
        spread = ", ".join(f"{n} at H = {h}" for h, n in enumerate(heights) if n)
        setup = (f"{args.sets} sets of 4–6 objects (seed 1); ROAR's knowledge from {tried} pair trials "
                 f"({100 * args.budget:.0f} % of the {83 * 82} ordered pairs) and every object's perception features; "
                 f"threshold {args.threshold}. The oracle's plan exists for {feasible} sets ({spread}); the share "
                 f"reached is over those. The oracle's executed tower is complete in {built_complete} sets; the "
                 f"share as good as it is over those. {learned[0].upper()}{learned[1:]}. "
                 f"Total run time {elapsed / 60:.1f} min.")  # fmt: skip
        record("towers", f"## Towers on ROAR's predicted effects, executed and fed back (issue 17)\n\n"
                         f"{stamp(command)}\n\n{setup}\n\n{results}\n\n### Targets\n\n{verdicts}")  # fmt: skip


def refits(conn: psycopg.Connection) -> str:
    """How often the learning loop refitted the stack matrix for the roar planner, and how long that took."""
    seconds = [float(t) for (t,) in conn.execute(
        "SELECT (metrics->'timings'->>'total')::float FROM roar.model_run "
        "WHERE table_name = 'roar.interaction' AND status = 'finished' ORDER BY id")]  # fmt: skip
    conn.rollback()
    if not seconds:
        return "no refit"
    return (f"{len(seconds)} refits of the 83 × 83 stack matrix for the roar planner (the first, with model "
            f"selection, {seconds[0]:.0f} s; the others {np.median(seconds[1:] or [0]):.1f} s median)")  # fmt: skip


def targets(tallies: dict[tuple[str, int], Tally], feasible: int) -> str:
    def share(name: str, run: int = 1) -> float:
        return sum(x.reached for x in tallies[(name, run)].outcomes) / max(feasible, 1)

    def mean(name: str, key: str, run: int = 1) -> float:
        return float(np.mean([getattr(x, key) for x in tallies[(name, run)].outcomes]))

    rows = [
        ["ROAR reaches the oracle's height in ≥ 80 % of sets", f"{100 * share('roar'):.0f} %", share("roar") >= 0.8],
        ["… with ≤ 1 re-plan per tower on average", f"{mean('roar', 'replans'):.2f}", mean("roar", "replans") <= 1],
        ["ROAR beats observed-only", f"{100 * share('roar'):.0f} % vs {100 * share('observed'):.0f} %",
         share("roar") > share("observed")],
        ["ROAR beats random", f"{100 * share('roar'):.0f} % vs {100 * share('random'):.0f} %",
         share("roar") > share("random")],
        ["the second pass fails less (tumbles per tower, ROAR)",
         f"{mean('roar', 'tumbles'):.2f} → {mean('roar', 'tumbles', 2):.2f}",
         mean("roar", "tumbles", 2) < mean("roar", "tumbles")],
        ["… and deviates less (deviations per tower, tumbles included, ROAR)",
         f"{mean('roar', 'deviations'):.2f} → {mean('roar', 'deviations', 2):.2f}",
         mean("roar", "deviations", 2) < mean("roar", "deviations")],
    ]  # fmt: skip
    return table(["target", "measured", "verdict"], [[t, m, "met" if ok else "NOT met"] for t, m, ok in rows])


if __name__ == "__main__":
    main()
