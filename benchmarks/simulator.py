"""The simulator at full size: speed of the whole dataset, flat memory, effect distribution.

    python -m benchmarks.simulator [--workers 2] [--record]

* the full set (4 single-object actions on each of the 83 objects, stack on
  every ordered pair: 7,138 interactions) with ``--workers`` processes, as
  interactions per second, against the 5-minute target;
* memory of one simulator process over 2,000 consecutive interactions (RSS at
  the start and at the end: the world is reset per trial, so it stays flat);
* the effect distribution per shape-class pair, written to docs/sim.md with
  before/after pictures in docs/img/.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter, defaultdict

import psutil

from benchmarks.common import REPO, record, stamp, table
from roar.sim import actions, dataset, render
from roar.sim.objects import BY_NAME, LIBRARY, SHAPES

PICTURES = [
    ("stack", "ball-small,cup-large"),
    ("stack", "inverted-cup-large,box-xs"),
    ("stack", "box-small,box-large"),
    ("stack", "box-small,ball-large"),
    ("front-poke", "tall-block-large"),
    ("front-poke", "lying-cylinder-large"),
]


def full_run(workers: int) -> tuple[list[actions.Interaction], float]:
    tasks = dataset.plan_tasks(LIBRARY, actions.ACTIONS)
    started = time.perf_counter()
    results = list(dataset.simulate(tasks, seed=0, workers=workers))
    return results, time.perf_counter() - started


def memory_run(trials: int = 2000) -> tuple[float, float, float]:
    tasks = dataset.plan_tasks(LIBRARY, ["stack"])[:trials]
    process = psutil.Process()
    samples = []
    for k, task in enumerate(tasks):
        dataset.run_task((0, task))
        if k in (99, len(tasks) - 1) or k % 500 == 0:
            samples.append(process.memory_info().rss / 2**20)
    return samples[1], samples[-1], max(samples)


def distribution(results: list[actions.Interaction]) -> tuple[str, str]:
    stack: dict[tuple[str, str], Counter] = defaultdict(Counter)
    single: dict[tuple[str, str], Counter] = defaultdict(Counter)
    for r in results:
        if r.action == "stack":
            stack[(BY_NAME[r.other_object].shape, BY_NAME[r.object].shape)][r.effect] += 1
        else:
            single[(BY_NAME[r.object].shape, r.action)][r.effect] += 1

    def cell(counter: Counter) -> str:
        total = sum(counter.values())
        return ", ".join(f"{e} {100 * n / total:.0f}%" for e, n in counter.most_common())

    single_rows = [[shape, *(cell(single[(shape, a)]) for a in actions.SINGLE_ACTIONS)] for shape in SHAPES]
    stack_rows = [[above, *(cell(stack[(above, below)]) for below in SHAPES)] for above in SHAPES]
    return (
        table(["shape", *actions.SINGLE_ACTIONS], single_rows),
        table(["released ↓ / below →", *SHAPES], stack_rows),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--record", action="store_true")
    args = parser.parse_args()
    results, elapsed = full_run(args.workers)
    rate = len(results) / elapsed
    speed = table(
        ["interactions", "workers", "time", "interactions/s", "target"],
        [
            [
                len(results),
                args.workers,
                f"{elapsed:.0f} s",
                f"{rate:.1f}",
                "≤ 300 s: " + ("met" if elapsed <= 300 else "NOT met"),
            ]
        ],
    )
    print(speed, flush=True)
    start, end, peak = memory_run()
    memory = table(
        ["interactions in one process", "RSS after 100", "RSS at the end", "peak"],
        [["2000", f"{start:.0f} MiB", f"{end:.0f} MiB", f"{peak:.0f} MiB"]],
    )
    print(memory, flush=True)
    single, stack = distribution(results)
    print(single + "\n\n" + stack)
    if args.record:
        command = f"python -m benchmarks.simulator --workers {args.workers} --record"
        record("simulator", f"## Simulator (issue 6)\n\n{stamp(command)}\n\n{speed}\n\n{memory}")
        pictures = []
        for action, names in PICTURES:
            file = f"img/sim_{action}_{names.replace(',', '_on_')}.png"
            result = render.render(action, [BY_NAME[n] for n in names.split(",")], REPO / "docs" / file)
            pictures.append(f"![{action} {names} → {result.effect}]({file})")
        record(
            "sim_distribution",
            f"## Effect distribution (seed 0, all 83 objects)\n\n{stamp(command)}\n\n"
            f"### Single-object actions, per shape class\n\n{single}\n\n"
            f"### Stack, per (released object, object below) shape classes\n\n{stack}\n\n"
            "### Pictures\n\n" + "\n".join(pictures),
            doc=REPO / "docs" / "sim.md",
        )


if __name__ == "__main__":
    main()
