"""Towers that compose (issue 27): learning passes over new sets, then held-out sets, in the simulator.

    python -m benchmarks.towers [--train 16] [--passes 2] [--held-out 16] [--workers 2] [--record]

Every set (4–6 objects of the catalogue, drawn at random) has all its ordered
pairs tried first in the simulator: every planner below knows the same pair
effects, the pair oracle's. What differs is what each does with a tower:

* ``roar`` — the context planner (:mod:`roar.planning.context`): context
  effects where the knowledge has them (the context learner's calibrated
  probabilities, updated with what was observed in that very context; an
  effect other than the pair's is planned at p ≥ 0.5), pair effects
  elsewhere, each at the probability the context gives it; the monitor takes
  a step that raised the tower above its plan off again and re-plans
  (``recover``); every step is stored as a context observation;
* ``roar, no learner`` — the same with observed context effects only (the
  ablation: what the learner adds);
* ``pair oracle`` — the tower monitor on pair effects only (issue 17's
  oracle), no recovery;
* ``observed-only`` — pair effects of a random 30 % of the set's pairs (the
  pairs a user would have tried), no context, no recovery;
* ``random`` — a random order.

The learning passes build ``--train`` sets (``--passes`` times) with the
``roar`` planner, filling the context knowledge; the held-out sets (drawn
from another seed) are then built once by every planner, and the context
knowledge keeps learning from them only for the two ``roar`` rows (each its
own copy). A set counts as reached when its tower holds every object at no
more levels than the pair oracle's plan said (the issue's target).

The context learner's object features here are the catalogue's geometry
(extents, mass, friction, shape, opening): the product reads perception
features from ``roar.object_feature`` instead (:class:`DatabaseContext`);
the run keeps to the simulator and memory so it stays within minutes.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmarks.common import record, stamp, table
from roar.learners.context import ContextEffectClassifier, PairEffectBaseline
from roar.planning.adapters.learned import LearnedContext, context_row
from roar.planning.adapters.memory import MemoryEffects, MemoryWriteBack, NoWait
from roar.planning.context import EFFECTS, ContextEffects, ContextObservation, context_planner
from roar.planning.ports import EffectAnswer
from roar.planning.search import PlanningError
from roar.planning.tower_monitor import Planner, TowerRun, build_tower, knowledge_planner, random_planner
from roar.planning.towers import Stack, plan_tower, plannable, tower_domain
from roar.sim import dataset
from roar.sim.objects import BY_NAME, LIBRARY
from roar.towers import SimTowerWorld

FIGURE = Path(__file__).resolve().parents[1] / "docs" / "img" / "tower_context_curve.png"
SHAPES = sorted({o.shape for o in LIBRARY})
OPENINGS = ("up", "down", "through")
THRESHOLD = 0.5


def geometry(name: str) -> np.ndarray:
    obj = BY_NAME[name]
    hollow = getattr(obj, "hollow", None)
    return np.array([*obj.extents, obj.mass, obj.friction, *(float(obj.shape == s) for s in SHAPES),
                     *(float(hollow == h) for h in OPENINGS)])  # fmt: skip


FEATURES = {o.name: geometry(o.name) for o in LIBRARY}


def draw(n: int, seed: int) -> list[list[str]]:
    rng = np.random.default_rng(seed)
    names = [o.name for o in LIBRARY]
    return [[str(o) for o in rng.choice(names, size=int(rng.integers(4, 7)), replace=False)] for _ in range(n)]


def pair_truth(objects: Sequence[str], workers: int) -> dict[tuple[str, str], EffectAnswer]:
    tasks = dataset.plan_tasks([BY_NAME[o] for o in objects], ["stack"])
    return {t.pair: EffectAnswer(t.effect, 1.0, "observed") for t in dataset.simulate(tasks, seed=0, workers=workers)}


def planned_levels(objects: Sequence[str], truth: dict[tuple[str, str], EffectAnswer]) -> int | None:
    try:
        return plan_tower(tower_domain(), objects, plannable(truth, 1.0), Stack()).levels
    except PlanningError:
        return None


@dataclass
class Knowledge:
    """The context observations one ``roar`` variant has gathered, and its learner (refitted when they grow)."""

    learn: bool
    seen: list[ContextObservation] = field(default_factory=list)
    fitted: tuple[int, LearnedContext | None] = (-1, None)

    def contexts(self, pair: dict[tuple[str, str], EffectAnswer]) -> Callable[[Sequence[str]], ContextEffects]:
        def read(_: Sequence[str]) -> ContextEffects:
            learned = None
            if self.learn:
                if self.fitted[0] != len(self.seen):
                    self.fitted = (len(self.seen), LearnedContext.fit(self.seen, self.all_pairs, FEATURES))
                learned = self.fitted[1]
            return ContextEffects(self.seen, learned)

        return read

    all_pairs: dict[tuple[str, str], EffectAnswer] = field(default_factory=dict)


def run_roar(objects: list[str], k: int, truth: dict, knowledge: Knowledge) -> TowerRun:
    knowledge.all_pairs.update(truth)
    effects = MemoryEffects(truth)
    write_back = MemoryWriteBack()
    write_back.context = knowledge.seen  # the knowledge grows with every step, as roar.tower_context does
    planner = context_planner(effects, knowledge.contexts(truth), THRESHOLD)
    return build_tower(objects, planner, SimTowerWorld(seed=k), write_back, NoWait(), recover=True)


def run_pairs(objects: list[str], k: int, planner: Planner) -> TowerRun:
    return build_tower(objects, planner, SimTowerWorld(seed=k), MemoryWriteBack(), NoWait())


def observed_subset(truth: dict, k: int) -> dict:
    rng = np.random.default_rng(1000 + k)
    pairs = sorted(truth)
    keep = rng.choice(len(pairs), size=max(1, round(0.3 * len(pairs))), replace=False)
    return {pairs[i]: truth[pairs[i]] for i in keep}


def reached(run: TowerRun, target: int | None) -> bool:
    return target is not None and run.complete and run.stack.levels <= target


def learner_check(train: Sequence[ContextObservation], held: Sequence[ContextObservation],
                  pair: dict[tuple[str, str], EffectAnswer]) -> str:  # fmt: skip
    """The context learner fitted on the learning passes' releases against the pair baseline, on the held-out
    sets' releases (onto towers of two or more): accuracy and log-loss, each beside the baseline's."""
    from sklearn.metrics import log_loss

    rows = [[o for o in part if o.context.support is not None] for part in (train, held)]
    if not rows[0] or not rows[1]:
        return "too few releases onto towers of two or more to test the context learner"
    X, Xh = (np.stack([context_row(o.context, o.above, pair, FEATURES) for o in part]) for part in rows)
    y, yh = (np.array([o.effect for o in part]) for part in rows)
    scores = []
    for model in (ContextEffectClassifier().fit(X, y), PairEffectBaseline(effects=EFFECTS).fit(X, y)):
        proba = np.zeros((len(yh), len(EFFECTS)))
        for j, c in enumerate(model.classes_):
            proba[:, EFFECTS.index(str(c))] = model.predict_proba(Xh)[:, j]
        proba = np.clip(proba, 1e-6, None)
        proba /= proba.sum(axis=1, keepdims=True)
        accuracy = float(np.mean(np.array(EFFECTS)[proba.argmax(axis=1)] == yh))
        scores.append((accuracy, log_loss(yh, proba, labels=list(EFFECTS))))
    (a, ll), (ba, bll) = scores
    return (f"the context learner, fitted on the {len(y)} releases onto towers of two or more of the learning "
            f"passes, predicts the {len(yh)} of ROAR's held-out towers with accuracy {100 * a:.0f} % (the pair "
            f"baseline {100 * ba:.0f} %, ratio {a / max(ba, 1e-9):.2f}) and log-loss {ll:.2f} (baseline {bll:.2f}, "
            f"ratio {ll / max(bll, 1e-9):.2f})")  # fmt: skip


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", type=int, default=16, help="sets of the learning passes")
    parser.add_argument("--passes", type=int, default=2)
    parser.add_argument("--held-out", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2, help="simulator processes for the pair trials")
    parser.add_argument("--record", action="store_true")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    train, held = draw(args.train, seed=11), draw(args.held_out, seed=12)
    if shared := {frozenset(s) for s in train} & {frozenset(s) for s in held}:
        raise SystemExit(f"held-out sets must be new: {sorted(map(sorted, shared))} are learning sets too")
    truths = {tuple(s): pair_truth(s, args.workers) for s in [*train, *held]}
    print(f"pair trials of {len(truths)} sets ({time.perf_counter() - started:.0f} s)", flush=True)
    knowledge = Knowledge(learn=True)
    curve: list[tuple[int, bool]] = []
    for p in range(args.passes):
        for k, objects in enumerate(train):
            truth = truths[tuple(objects)]
            run = run_roar(objects, 100 * p + k, truth, knowledge)
            curve.append((len(curve) + 1, reached(run, planned_levels(objects, truth))))
        share = np.mean([ok for _, ok in curve[-len(train):]])
        print(f"learning pass {p + 1}: {100 * share:.0f} % reached, {len(knowledge.seen)} context observations "
              f"({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
    learned_on = len(knowledge.seen)
    ablation = Knowledge(learn=False, seen=list(knowledge.seen), all_pairs=dict(knowledge.all_pairs))
    rows = {}
    variants: dict[str, Callable[[list[str], int, dict], TowerRun]] = {
        "roar": lambda o, k, t: run_roar(o, k, t, knowledge),
        "roar, no learner (ablation)": lambda o, k, t: run_roar(o, k, t, ablation),
        "pair oracle": lambda o, k, t: run_pairs(o, k, knowledge_planner(tower_domain(), MemoryEffects(t), 1.0)),
        "observed-only": lambda o, k, t: run_pairs(o, k, knowledge_planner(tower_domain(),
                                                                          MemoryEffects(observed_subset(t, k)), 1.0)),
        "random": lambda o, k, t: run_pairs(o, k, random_planner(np.random.default_rng(k))),
    }  # fmt: skip
    targets = [planned_levels(o, truths[tuple(o)]) for o in held]
    feasible = sum(t is not None for t in targets)
    for name, build in variants.items():
        t0 = time.perf_counter()
        runs = [build(o, 1000 + k, truths[tuple(o)]) for k, o in enumerate(held)]
        wins = [reached(r, t) for r, t in zip(runs, targets, strict=True)]
        for k, (r, t) in enumerate(zip(runs, targets, strict=True)):
            bases = "".join(s.planned.fact.basis[0] if s.planned.fact else "." for s in r.steps)  # p|c per step
            print(f"    set {k}: target {t}, built {r.stack.levels} levels, {len(r.stack.objects)}/{len(r.objects)} "
                  f"objects, {r.replans} re-plans, {r.failures} tumbles, bases {bases}"
                  + (f" ({r.stopped})" if r.stopped and not r.complete else ""), flush=True)  # fmt: skip
        rows[name] = (sum(wins), [r.replans for r in runs], [r.removals for r in runs], [r.failures for r in runs],
                      time.perf_counter() - t0)  # fmt: skip
        if name == "roar":
            start = len(curve)
            curve += [(start + j + 1, w) for j, w in enumerate(wins)]
        print(f"  {name}: {sum(wins)} of {feasible} ({time.perf_counter() - t0:.0f} s)", flush=True)
    check = learner_check(knowledge.seen[:learned_on], knowledge.seen[learned_on:], knowledge.all_pairs)
    print(check, flush=True)
    report(args, rows, feasible, curve, len(knowledge.seen), time.perf_counter() - started, check)


def report(args: argparse.Namespace, rows: dict, feasible: int, curve: list[tuple[int, bool]], seen: int,
           elapsed: float, check: str) -> None:  # fmt: skip
    def pct(n: int) -> str:
        return f"{100 * n / max(feasible, 1):.0f} %"

    body = [[name, pct(w), f"{np.mean(r):.2f}", f"{np.mean(m):.2f}", f"{np.mean(f):.2f}", f"{s:.0f} s"]
            for name, (w, r, m, f, s) in rows.items()]  # fmt: skip
    results = table(["planner", "held-out sets reached", "re-plans / tower", "removals / tower", "tumbles / tower",
                     "time"], body)  # fmt: skip
    roar, oracle = rows["roar"][0] / max(feasible, 1), rows["pair oracle"][0] / max(feasible, 1)
    replans = float(np.mean(rows["roar"][1]))
    checks = [["ROAR reaches the planned height in ≥ 80 % of held-out sets", f"{100 * roar:.0f} %", roar >= 0.8],
              ["… with ≤ 1 re-plan per tower on average", f"{replans:.2f}", replans <= 1],
              ["the pair oracle beaten by ≥ 10 points", f"{100 * roar:.0f} % vs {100 * oracle:.0f} %",
               roar - oracle >= 0.1 - 1e-9]]  # fmt: skip
    verdicts = table(["target", "measured", "verdict"], [[t, m, "met" if ok else "NOT met"] for t, m, ok in checks])
    print(results, verdicts, sep="\n\n")
    figure(curve, args.train * args.passes)
    print(f"total {elapsed / 60:.1f} min")
    if not args.record:
        return
    command = (f"python -m benchmarks.towers --train {args.train} --passes {args.passes} --held-out {args.held_out} "
               f"--workers {args.workers} --record")  # fmt: skip
    setup = (f"{args.passes} learning passes over {args.train} sets (seed 11), then {args.held_out} held-out sets "
             f"(seed 12), 4–6 objects each; every pair of every set tried first (all planners know the pair "
             f"oracle's pair effects). The pair oracle's plan exists for {feasible} held-out sets; shares are over "
             f"those. {seen} context observations at the end; {check}. "
             f"Total run time {elapsed / 60:.1f} min.")  # fmt: skip
    record("tower-context", f"## Towers that compose: context effects learned from execution (issue 27)\n\n"
                            f"{stamp(command)}\n\n{setup}\n\n{results}\n\n"
                            f"![ROAR's success against executed towers](img/{FIGURE.name})\n\n"
                            f"### Targets\n\n{verdicts}")  # fmt: skip


def figure(curve: list[tuple[int, bool]], learning: int) -> None:
    """Success against executed towers: a running mean (8 towers), learning passes then held-out sets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([n for n, _ in curve])
    y = np.array([float(ok) for _, ok in curve])
    window = max(1, min(8, len(y)))
    smooth = np.convolve(y, np.ones(window) / window, mode="valid")
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(x[window - 1:], smooth, color="tab:blue", label=f"ROAR, running mean of {window} towers")
    ax.axvline(learning + 0.5, color="grey", linestyle="--", label="learning passes | held-out sets")
    ax.set_xlabel("executed towers")
    ax.set_ylabel("reached the planned height")
    ax.set_ylim(0, 1.05)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
