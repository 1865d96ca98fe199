"""Does ROAR's confidence match its accuracy, on tables of every size? (issue 22)

    python -m benchmarks.calibration [--tables 40] [--record]

Every table goes through the worker's own path (``refit.fit_relation_matrix``:
model selection, the calibrator, the evidence strata), its hidden cells are
predicted, and the predictions are compared with the truth. Three families,
none of them used while writing the calibrator (its only hyper-parameter, the
shrinkage, is chosen by cross-validation inside each table):

* **small multi-class** (``--tables`` tables): 11 objects × 4 actions × 3
  tools, 5 effects; one dominant effect, one tool that flips it for some
  actions, a heavy object class that resists, 5–10 % label noise; 20–60 cells
  observed at random, the rest hidden;
* **one-sided columns**: 40 objects × 12 affordance columns whose rate of
  "true" is drawn from a U-shaped Beta(0.4, 0.4) (many columns nearly
  unanimous), 8–15 % observed: most columns are observed with one value only;
* **planted matrices**: the 83 × 83 stacking matrix (roar.learners.datasets,
  5 % noise, seeds 11–13) at 2–50 % observed, without and with side features.

Per family and setting: accuracy, mean confidence and their gap, ECE (10
bins) of the calibrated confidence, and of the selected learner's own
probabilities (``raw``, the baseline: the same model without the calibrator).
Required: ECE ≤ 0.05 and |mean confidence − accuracy| ≤ 0.05. ``--record``
writes the table into docs/benchmarks.md and a reliability diagram per
family into docs/img/.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from collections.abc import Iterator

import numpy as np

from benchmarks.common import REPO, record, stamp, table
from roar.learners.calibration import expected_calibration_error, reliability_bins
from roar.learners.datasets import make_stacking_matrix
from roar.worker import refit

EFFECTS = ("pushed", "rolled", "lifted", "nothing", "broken")
Table = tuple[list[tuple], list[tuple], dict]  # (observed cells, hidden cells with truth, side features)


def small_tool_table(seed: int) -> Table:
    rng = np.random.default_rng(seed)
    objects = [f"object{i}" for i in range(11)]
    actions, tools = [f"action{a}" for a in range(4)], [f"tool{t}" for t in range(3)]
    dominant, flipped, resisted = rng.choice(len(EFFECTS), 3, replace=False)
    flip_tool, flip_actions = tools[rng.integers(3)], set(rng.choice(actions, rng.integers(1, 3), replace=False))
    heavy = set(rng.choice(objects, 3, replace=False))
    noise = rng.uniform(0.05, 0.10)
    cells = []
    for o in objects:
        for a in actions:
            for t in tools:
                e = dominant
                if t == flip_tool and a in flip_actions:
                    e = flipped
                elif o in heavy and a == actions[0]:
                    e = resisted
                if rng.random() < noise:
                    e = rng.choice([x for x in range(len(EFFECTS)) if x != e])
                cells.append((o, f"{a}/{t}", EFFECTS[e]))
    order = rng.permutation(len(cells))
    n_observed = int(rng.integers(20, 61))
    return [cells[i] for i in order[:n_observed]], [cells[i] for i in order[n_observed:]], {}


def one_sided_table(seed: int) -> Table:
    rng = np.random.default_rng(seed)
    rates = rng.beta(0.4, 0.4, 12)
    kinds = rng.integers(0, 3, 40)
    kind_shift = rng.normal(0, 1.0, (3, 12))
    cells = []
    for i in range(40):
        for j in range(12):
            logit = np.log(rates[j] + 1e-3) - np.log1p(-rates[j] + 1e-3) + kind_shift[kinds[i], j]
            cells.append((f"object{i}", f"column{j}", bool(rng.random() < 1 / (1 + np.exp(-logit)))))
    order = rng.permutation(len(cells))
    n_observed = int(len(cells) * rng.uniform(0.08, 0.15))
    return [cells[i] for i in order[:n_observed]], [cells[i] for i in order[n_observed:]], {}


def planted_table(seed: int, fraction: float, features: bool) -> Table:
    data = make_stacking_matrix(83, noise=0.05, random_state=seed)
    cells = [(data.objects[b], data.objects[a], str(data.effect[b, a])) for b in range(83) for a in range(83)]
    order = np.random.default_rng(1000 * seed + int(100 * fraction)).permutation(len(cells))
    cut = max(round(fraction * len(cells)), 4)
    side = {data.objects[i]: data.basic_features[i] for i in range(83)} if features else {}
    return [cells[i] for i in order[:cut]], [cells[i] for i in order[cut:]], side


def evaluate(observed: list[tuple], hidden: list[tuple], features: dict,
             same: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(calibrated confidence, raw confidence, right) of the hidden cells, through the worker's refit."""
    # the hidden cells are asked for, as a user asks (a NULL row): every one of them is answered
    requested = [(r, c) for r, c, _ in hidden]
    fit = refit.fit_relation_matrix(observed, requested, features or None, same, refit.Limits(suggestions=0))
    truth = {(r, c): v for r, c, v in hidden}
    predicted = {(r, c): (v, p) for r, c, v, p in fit.predictions if (r, c) in truth}
    cells = [cell for cell in truth if cell in predicted]
    right = np.array([predicted[cell][0] == truth[cell] for cell in cells])
    confidence = np.array([predicted[cell][1] for cell in cells])
    raw = confidence
    if fit.model is not None and fit.model.constant is None:
        proba, _ = fit.model.raw(np.array(cells, dtype=object))
        raw = proba.max(axis=1)
    return confidence, raw, right


SMALL_SEED = 7000  # the recorded block of small tables; --small-seed draws another, to see the spread


def families(tables: int, planted_seeds: int = 3, small_seed: int = SMALL_SEED,
             small_only: bool = False) -> Iterator[tuple[str, str, Table, bool]]:  # fmt: skip
    for seed in range(tables):
        yield "small multi-class", "20–60 cells", small_tool_table(small_seed + seed), False
    if small_only:
        return
    for seed in range(tables):
        yield "one-sided columns", "8–15 % of 40 × 12", one_sided_table(8000 + seed), False
    for fraction in (0.02, 0.05, 0.10, 0.20, 0.50):
        for features in (False, True):
            for seed in (11, 12, 13)[:planted_seeds]:
                label = f"{fraction:.0%} observed" + (", features" if features else "")
                yield "planted 83 × 83", label, planted_table(seed, fraction, features), True


def run(tables: int, planted_seeds: int = 3, small_seed: int = SMALL_SEED,
        small_only: bool = False) -> tuple[list[list], dict]:  # fmt: skip
    pooled: dict[tuple[str, str], list] = defaultdict(list)
    for family, setting, (observed, hidden, features), same in families(tables, planted_seeds, small_seed,
                                                                        small_only):  # fmt: skip
        pooled[(family, setting)].append(evaluate(observed, hidden, features, same))
        print(f"{family}, {setting}: {len(pooled[(family, setting)])} table(s)", flush=True)
    rows, by_family = [], defaultdict(list)
    for (family, setting), parts in pooled.items():
        conf, raw, right = (np.concatenate([p[i] for p in parts]) for i in range(3))
        by_family[family].append((conf, right))
        ece, gap = expected_calibration_error(conf, right), abs(conf.mean() - right.mean())
        met = "yes" if ece <= 0.05 and gap <= 0.05 else "**no**"
        rows.append([family, setting, len(parts), len(right), f"{right.mean():.3f}", f"{conf.mean():.3f}",
                     f"{gap:.3f}", f"{ece:.3f}", f"{expected_calibration_error(raw, right):.3f}",
                     f"{raw.mean():.3f}", met])  # fmt: skip
    return rows, by_family


def plot(by_family: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    for family, parts in by_family.items():
        conf, right = np.concatenate([c for c, _ in parts]), np.concatenate([r for _, r in parts])
        bins = reliability_bins(conf, right)
        figure, axis = plt.subplots(figsize=(4.5, 4.5))
        axis.plot([0, 1], [0, 1], color="grey", linestyle="--", label="perfect calibration")
        axis.scatter([b[2] for b in bins], [b[3] for b in bins], s=[15 + 400 * b[1] / len(conf) for b in bins],
                     alpha=0.7, label="held-out cells (area: share)")  # fmt: skip
        axis.plot([b[2] for b in bins], [b[3] for b in bins], alpha=0.5)
        axis.set(xlim=(0, 1.02), ylim=(0, 1.02), xlabel="confidence ROAR gave", ylabel="fraction right",
                 title=f"{family}: ECE {expected_calibration_error(conf, right):.3f}")  # fmt: skip
        axis.legend(loc="lower right", fontsize=8)
        figure.tight_layout()
        name = f"calibration_{family.split()[0].replace('-', '_')}.png"
        figure.savefig(REPO / "docs" / "img" / name, dpi=100)
        plt.close(figure)
        names.append(name)
    return names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tables", type=int, default=40, help="tables per small family")
    parser.add_argument("--planted-seeds", type=int, default=3, choices=(1, 2, 3),
                        help="data seeds per planted setting (11, 12, 13; each 83 x 83 fit takes minutes)")
    parser.add_argument("--small-seed", type=int, default=SMALL_SEED,
                        help="first data seed of the small tables (another block shows the spread of the draw)")
    parser.add_argument("--small-only", action="store_true", help="the small multi-class family only")
    parser.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    args = parser.parse_args()
    if args.record and (args.small_only or args.small_seed != SMALL_SEED):
        parser.error("--record is for the whole benchmark on its own seeds (no --small-only, no --small-seed)")
    rows, by_family = run(args.tables, args.planted_seeds, args.small_seed, args.small_only)
    header = ["family", "setting", "tables", "hidden cells", "accuracy", "mean confidence", "gap", "ECE",
              "ECE raw (baseline)", "mean confidence raw", "ECE ≤ 0.05 and gap ≤ 0.05"]  # fmt: skip
    text = table(header, rows)
    print(text)
    if args.record:
        figures = plot(by_family)
        pictures = "\n".join(f"![{name}](img/{name})" for name in figures)
        command = (f"python -m benchmarks.calibration --tables {args.tables} --planted-seeds {args.planted_seeds} "
                   "--record")
        record("calibration", f"## Calibration at every table size (issue 22)\n\n{stamp(command)}\n\n{text}\n\n"
                              f"{pictures}")  # fmt: skip


if __name__ == "__main__":
    main()
