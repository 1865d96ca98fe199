"""Relational learners, model selection, calibration and active learning (issue 13).

    python -m benchmarks.relational [--repeats 2] [--record]

Every method runs on the same splits. Parts:

* block: the noiseless 1000 × 1000 matrix of 4 effects decided by 8 latent
  object classes, 5 % observed, 100,000 held-out cells, no features; each
  method in its own process (time and peak memory);
* planted: the synthetic stacking matrix (roar.learners.datasets) with
  83 objects, label noise 5 % and 10 %, data seeds 11–13 (none of them used
  while writing the learners), 2–50 % observed; the worker's model selection
  against the feature SVC and the relational learners alone, with and
  without side features; objects never observed;
* speed: 83 × 83 at 10 % and 50 % observed;
* active vs random: the planted matrix from 5 % observed (fixed 20 % test
  set never selected) and the demo's 10-object pybullet stack set through
  roar.exploration exactly as ``roar demo`` draws it.

``--record`` writes the tables into docs/benchmarks.md and the figures into
docs/img/ (reliability diagram, learning curves).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import Counter, defaultdict

import numpy as np

from benchmarks.common import REPO, mean_std, record, stamp, table
from roar.learners.baselines import MarginalFrequency, PairFeatureSVC
from roar.learners.calibration import expected_calibration_error, reliability_bins
from roar.learners.datasets import make_stacking_matrix
from roar.learners.factorization import RelationalFactorization
from roar.learners.knowledge_propagation import KnowledgePropagation
from roar.worker import engine
from roar.worker.candidates import Cells

FRACTIONS = (0.02, 0.05, 0.10, 0.20, 0.50)
NOISES = (0.05, 0.10)
DATA_SEEDS = (11, 12, 13)
DEMO_OBJECTS = (
    "box-small",
    "box-large",
    "ball-large",
    "cup-large",
    "tube-large",
    "inverted-cup-large",
    "tall-block-large",
    "lying-cylinder-large",
    "plate-small",
    "bowl-medium",
)  # fmt: skip  (roar demo's stack set)


# ------------------------------------------------------------------ block matrix, one process per method
BLOCK_SCRIPT = r"""
import json, resource, sys, time
import numpy as np
method = sys.argv[1]
n, latent, k = 1000, 8, 4
rng = np.random.default_rng(0)
cls = rng.integers(0, latent, n); rule = rng.integers(0, k, (latent, latent)); Y = rule[cls][:, cls].ravel()
observed = rng.choice(n * n, n * n // 20, replace=False)
rest = np.setdiff1d(np.arange(n * n), observed); test = rng.choice(rest, 100_000, replace=False)
pairs = lambda idx: np.column_stack([idx // n, idx % n])
from benchmarks.relational import plain_als, block_learner
if method != "plain ALS":
    block_learner(method).fit(pairs(observed[:200]), Y[observed[:200]])  # numba compilation outside the timing
t0 = time.perf_counter()
if method == "plain ALS":
    proba = plain_als(pairs(observed), Y[observed], pairs(test), n, k)
else:
    model = block_learner(method).fit(pairs(observed), Y[observed])
    proba = model.predict_proba(pairs(test))
seconds = time.perf_counter() - t0
right = proba.argmax(axis=1) == Y[test]
from roar.learners.calibration import expected_calibration_error
top = proba.max(axis=1)
print(json.dumps(dict(method=method, accuracy=float(right.mean()), seconds=seconds,
                      ece=expected_calibration_error(top, right), confidence=float(top.mean()),
                      rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20)))
"""


def block_learner(method: str):
    return {
        "RelationalFactorization": lambda: RelationalFactorization(random_state=0),
        "KnowledgePropagation": lambda: KnowledgePropagation(random_state=0),
        "marginal": MarginalFrequency,
    }[method]()


def plain_als(train: np.ndarray, y: np.ndarray, test: np.ndarray, n: int, k: int) -> np.ndarray:
    """The issue's reference: ALS of the centred one-hot effects, rank 12, ridge 0.5, 15 sweeps (dense numpy).

    Rows × (columns · k) with one entry per observed cell and category; its
    "probabilities" are the reconstructed indicators clipped and normalised.
    """
    rank, ridge, sweeps = 12, 0.5, 15
    rng = np.random.default_rng(0)
    target = np.eye(k)[y] - np.bincount(y, minlength=k) / len(y)
    U, V = rng.normal(0, 0.1, (n, rank)), rng.normal(0, 0.1, (n * k, rank))
    rows = np.repeat(train[:, 0], k)
    cols = (train[:, 1][:, None] * k + np.arange(k)).ravel()
    values = target.ravel()
    by_row = [np.flatnonzero(rows == i) for i in range(n)]
    by_col = [np.flatnonzero(cols == j) for j in range(n * k)]
    eye = ridge * np.eye(rank)
    for _ in range(sweeps):
        for i, idx in enumerate(by_row):
            F = V[cols[idx]]
            U[i] = np.linalg.solve(F.T @ F + eye, F.T @ values[idx])
        for j, idx in enumerate(by_col):
            F = U[rows[idx]]
            V[j] = np.linalg.solve(F.T @ F + eye, F.T @ values[idx])
    scores = np.einsum("nr,nkr->nk", U[test[:, 0]], V.reshape(n, k, rank)[test[:, 1]])
    scores = np.clip(scores + np.bincount(y, minlength=k) / len(y), 1e-3, None)
    return scores / scores.sum(axis=1, keepdims=True)


def block() -> tuple[str, dict]:
    rows, raw = [], {}
    for method in ("RelationalFactorization", "plain ALS", "KnowledgePropagation", "marginal"):
        done = subprocess.run(
            [sys.executable, "-c", BLOCK_SCRIPT, method], capture_output=True, text=True, check=True, cwd=REPO
        )
        r = json.loads(done.stdout.strip().splitlines()[-1])
        raw[method] = r
        rows.append([method, f"{r['accuracy']:.4f}", f"{r['seconds']:.1f} s", f"{r['ece']:.3f}",
                     f"{r['confidence']:.3f}", f"{r['rss']:.2f} GiB"])  # fmt: skip
        print(rows[-1], flush=True)
    header = ["method", "accuracy", "fit + predict 100k", "ECE", "mean confidence", "peak memory"]
    return table(header, rows), raw


# ------------------------------------------------------------------ planted matrices
def split(n_cells: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.random.default_rng(seed).permutation(n_cells)
    cut = max(round(fraction * n_cells), 4)
    return order[:cut], order[cut:]


def fit_predict(make, pairs, y, train, test, features=None):
    """Fit ``make()`` (seeded 0 where it takes a seed) on the train cells; probabilities of the test cells."""
    model = make()
    if "random_state" in model.get_params():
        model.set_params(random_state=0)
    if features is not None:
        model.fit(pairs[train], y[train], row_features=features, col_features=features)
    else:
        model.fit(pairs[train], y[train])
    proba = model.predict_proba(pairs[test])
    return model, proba


def scored(proba: np.ndarray, classes: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    right = classes[proba.argmax(axis=1)] == truth
    top = proba.max(axis=1)
    return {"acc": float(right.mean()), "ece": expected_calibration_error(top, right), "conf": float(top.mean())}


def planted(repeats: int):
    """Accuracy (and the selected model's calibration) per noise × fraction, mean over seeds × repeats."""
    results: dict = defaultdict(lambda: defaultdict(list))
    chosen: dict = defaultdict(Counter)
    reliability: list[tuple[np.ndarray, np.ndarray]] = []
    for noise in NOISES:
        for seed in DATA_SEEDS:
            data = make_stacking_matrix(83, noise=noise, random_state=seed)
            pairs, y = data.pairs(), data.effect.ravel()
            features = {i: data.basic_features[i] for i in range(83)}
            for fraction in FRACTIONS:
                for rep in range(repeats):
                    train, test = split(len(pairs), fraction, 1000 * seed + rep)
                    key = (noise, fraction)
                    for name, make, f in (
                        ("factorization", RelationalFactorization, None),
                        ("KP", KnowledgePropagation, None),
                        ("factorization+features", RelationalFactorization, features),
                        ("KP+features", KnowledgePropagation, features),
                        ("feature SVC", PairFeatureSVC, features),
                        ("marginal", MarginalFrequency, None),
                    ):
                        model, proba = fit_predict(make, pairs, y, train, test, f)
                        results[key][name].append(scored(proba, model.classes_, y[test]))
                    for name, feats in (("selected", (features, features)), ("selected, no features", (None, None))):
                        model = engine.select(Cells(pairs[train], y[train], feats, True), seed=0)
                        proba = model.predict_proba(pairs[test])
                        s = scored(proba, model.classes_, y[test])
                        results[key][name].append(s)
                        chosen[(key, name)][model.name] += 1
                        if name == "selected" and fraction == 0.10:
                            right = model.classes_[proba.argmax(axis=1)] == y[test]
                            reliability.append((proba.max(axis=1), right))
                print(f"noise {noise} seed {seed} {fraction:.0%} done", flush=True)
    return results, chosen, reliability


def unseen_objects(repeats: int) -> str:
    """Cells of 8 objects never observed (10 % of the other pairs observed): answered, with what confidence."""
    rows = defaultdict(list)
    for seed in DATA_SEEDS:
        data = make_stacking_matrix(83, noise=0.05, random_state=seed)
        pairs, y = data.pairs(), data.effect.ravel()
        features = {i: data.basic_features[i] for i in range(83)}
        for rep in range(repeats):
            rng = np.random.default_rng(500 + 10 * seed + rep)
            cold = set(rng.choice(83, 8, replace=False).tolist())
            involves = np.array([a in cold or b in cold for a, b in pairs])
            train = np.flatnonzero(~involves & (rng.random(len(pairs)) < 0.10))
            test = np.flatnonzero(involves)
            for name, feats in (("selected, with features", (features, features)), ("selected, no features", None)):
                model = engine.select(Cells(pairs[train], y[train], feats or (None, None), True), seed=0)
                rows[name].append(scored(model.predict_proba(pairs[test]), model.classes_, y[test]))
            marginal, proba = fit_predict(MarginalFrequency, pairs, y, train, test)
            rows["prior (smoothed marginals)"].append(scored(proba, marginal.classes_, y[test]))
    summary = [[name, *(mean_std([s[key] for s in v]) for key in ("acc", "conf", "ece"))] for name, v in rows.items()]
    return table(["cells of 8 never-observed objects", "accuracy", "mean confidence", "ECE"], summary)


# ------------------------------------------------------------------ speed
def speed() -> str:
    data = make_stacking_matrix(83, noise=0.05, random_state=11)
    pairs, y = data.pairs(), data.effect.ravel()
    features = {i: data.basic_features[i] for i in range(83)}
    RelationalFactorization(random_state=0).fit(pairs[:100], y[:100], features, features)  # compile
    rows = []
    for fraction in (0.10, 0.50):
        train, test = split(len(pairs), fraction, 0)
        timings = {}
        for name, make in (
            ("KnowledgePropagation + features", KnowledgePropagation),
            ("RelationalFactorization + features (λ, ρ, T chosen inside)", RelationalFactorization),
        ):
            t0 = time.perf_counter()
            model, proba = fit_predict(make, pairs, y, train, test, features)
            timings[name] = (time.perf_counter() - t0, scored(proba, model.classes_, y[test])["acc"])
        t0 = time.perf_counter()
        selected = engine.select(Cells(pairs[train[:-1]], y[train[:-1]], (features, features), True), seed=0)
        t_select = time.perf_counter() - t0
        t0 = time.perf_counter()
        selected.refit(Cells(pairs[train], y[train], (features, features), True))
        proba = selected.predict_proba(pairs[test])
        t_refit = time.perf_counter() - t0
        timings[f"the loop's refit after one new cell (chosen: {selected.name}, warm)"] = (
            t_refit, scored(proba, selected.classes_, y[test])["acc"])  # fmt: skip
        timings["model selection (all candidates, 5 folds + final fit)"] = (t_select, float("nan"))
        base = timings["KnowledgePropagation + features"][0]
        for name, (seconds, acc) in timings.items():
            rows.append([f"{fraction:.0%} ({len(train)} cells)", name, f"{seconds:.2f} s", f"{seconds / base:.2f}",
                         "" if np.isnan(acc) else f"{acc:.3f}"])  # fmt: skip
    return table(["83 × 83 observed", "fit + predict every other cell", "time", "ratio to KP", "accuracy"], rows)


# ------------------------------------------------------------------ active learning
def planted_curves(repeats: int, start: float = 0.05, batch: float = 0.02, stop: float = 0.25):
    from roar.learners.active import select

    data = make_stacking_matrix(83, noise=0.05, random_state=11)
    pairs, y = data.pairs(), data.effect.ravel()
    features = {i: data.basic_features[i] for i in range(83)}
    n = len(pairs)
    steps = round((stop - start) / batch)
    curves = {"active": np.zeros((repeats, steps + 1)), "random": np.zeros((repeats, steps + 1))}
    for rep in range(repeats):
        order = np.random.default_rng(700 + rep).permutation(n)
        test, pool = order[: n // 5], order[n // 5 :]
        first = list(pool[: round(start * n)])
        for strategy in curves:
            chosen = list(first)
            rng = np.random.default_rng(800 + rep)
            for step in range(steps + 1):
                model = RelationalFactorization(random_state=rep).fit(pairs[chosen], y[chosen], features, features)
                curves[strategy][rep, step] = float((model.predict(pairs[test]) == y[test]).mean())
                if step == steps:
                    break
                taken = set(chosen)
                remaining = np.array([i for i in pool if i not in taken])
                size = round(batch * n)
                if strategy == "random":
                    new = rng.choice(remaining, size, replace=False)
                else:
                    cand = [tuple(p) for p in pairs[remaining].tolist()]
                    proba = model.predict_proba(pairs[remaining])
                    new = remaining[select(proba, cand, size, [tuple(p) for p in pairs[chosen].tolist()], rep)]
                chosen += list(new)
        print(f"active-learning repeat {rep} done", flush=True)
    return start + batch * np.arange(steps + 1), curves


def demo_curves(repeats: int):
    from roar import exploration
    from roar.sim import dataset, objects

    chosen = [objects.BY_NAME[n] for n in DEMO_OBJECTS]
    results = list(dataset.simulate(dataset.plan_tasks(chosen, ["stack"]), seed=0, workers=1))
    truth = {r.pair: r.effect for r in results}
    features = {name: list(v.values()) for name, v in dataset.observe_all(chosen, seed=0)}
    curves = {}
    for strategy in exploration.STRATEGIES:
        runs = [
            exploration.explore(truth, strategy, 40, lambda ps: [truth[p] for p in ps], 8, 10, seed, features)
            for seed in range(repeats)
        ]
        curves[strategy] = np.array([r.accuracy for r in runs])
        tried = runs[0].tried
    return np.array(tried) / len(truth), curves


def curve_table(fractions, curves, label: str) -> tuple[str, str]:
    """The curves as a table, and the verdict: mean accuracy after the first batch (which both share), ties
    not counted as wins (roar.exploration.verdict)."""
    from roar import exploration

    rows = []
    for i, f in enumerate(fractions):
        gap = curves["active"][:, i].mean() - curves["random"][:, i].mean()
        rows.append([f"{f:.0%}", mean_std(curves["active"][:, i]), mean_std(curves["random"][:, i]), f"{gap:+.3f}"])
    mean = {name: exploration.Curve(name, [], list(curves[name].mean(axis=0))) for name in ("active", "random")}
    return table([label, "active", "random", "active − random"], rows), str(
        exploration.verdict(mean["active"], mean["random"])
    )


def plot_curves(panels, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4))
    for ax, (title, fractions, curves) in zip(np.atleast_1d(axes), panels, strict=True):
        for name, values in curves.items():
            mean, std = values.mean(axis=0), values.std(axis=0)
            ax.plot(fractions * 100, mean, marker=".", label=f"{name} ({len(values)} repeats)")
            ax.fill_between(fractions * 100, mean - std, mean + std, alpha=0.2)
        ax.set_xlabel("cells observed (%)")
        ax.set_ylabel("accuracy")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_reliability(confidence: np.ndarray, right: np.ndarray, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = reliability_bins(confidence, right)
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot([0, 1], [0, 1], color="grey", lw=1, ls="--", label="perfect calibration")
    ax.plot([b[2] for b in bins], [b[3] for b in bins], marker="o", label="selected learner")
    for _, cells, conf, acc in bins:
        ax.annotate(str(cells), (conf, acc), textcoords="offset points", xytext=(4, -10), fontsize=7)
    ax.set_xlabel("confidence")
    ax.set_ylabel("fraction right")
    ax.set_title("held-out cells, planted matrices, 10 % observed")
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=2, help="splits per data seed (3 seeds each)")
    parser.add_argument("--curve-repeats", type=int, default=10)
    parser.add_argument("--skip-block", action="store_true", help="leave out the 1000 × 1000 matrix")
    parser.add_argument("--record", action="store_true", help="write the results into docs/benchmarks.md")
    parser.add_argument(
        "--only", choices=("unseen", "speed"), help="run one part alone, recorded in a section of its own"
    )
    args = parser.parse_args()
    if args.only:
        return part(args.only, args.repeats, args.record)
    started = time.time()
    load = os.getloadavg()[0]
    block_table, block_raw = ("(not run)", {}) if args.skip_block else block()
    print(block_table + "\n", flush=True)
    results, chosen, reliability = planted(args.repeats)
    names_f = ["selected", "factorization+features", "KP+features", "feature SVC", "factorization", "KP", "marginal"]
    names_nf = ["selected, no features", "factorization", "KP", "marginal"]
    tables, targets = {}, []
    for title, names in (("with features", names_f), ("without features", names_nf)):
        rows = []
        for (noise, fraction), by in sorted(results.items()):
            pick = chosen[((noise, fraction), names[0])].most_common(2)
            rows.append([f"{noise:.0%}", f"{fraction:.0%}", *[mean_std([s["acc"] for s in by[m]]) for m in names],
                         ", ".join(f"{m} ×{c}" for m, c in pick)])  # fmt: skip
        tables[title] = table(["noise", "observed", *names, "chosen (most often)"], rows)
        print(tables[title] + "\n", flush=True)
    calibration_rows = []
    for (noise, fraction), by in sorted(results.items()):
        for name in ("selected", "selected, no features"):
            s = by[name]
            calibration_rows.append(
                [
                    f"{noise:.0%}",
                    f"{fraction:.0%}",
                    name,
                    mean_std([v["ece"] for v in s]),
                    f"{np.mean([v['conf'] for v in s]) - np.mean([v['acc'] for v in s]):+.3f}",
                ]
            )
    calibration = table(["noise", "observed", "learner", "ECE", "mean confidence − accuracy"], calibration_rows)
    print(calibration + "\n", flush=True)
    unseen = unseen_objects(args.repeats)
    print(unseen + "\n", flush=True)
    speeds = speed()
    print(speeds + "\n", flush=True)
    fractions, curves = planted_curves(args.curve_repeats)
    planted_curve, p_verdict = curve_table(fractions, curves, "observed (83 × 83, fixed test set)")
    demo_fractions, demo = demo_curves(args.curve_repeats)
    demo_curve, d_verdict = curve_table(demo_fractions, demo, "tried (demo's 90 stack pairs, untried cells)")
    print(planted_curve + "\n\n" + demo_curve + "\n", flush=True)

    # targets
    if block_raw:
        r = block_raw["RelationalFactorization"]
        ok = r["accuracy"] >= 0.98 and r["seconds"] <= 20 and r["rss"] <= 2
        targets.append(f"block 1000 × 1000: accuracy {r['accuracy']:.4f}, {r['seconds']:.1f} s, {r['rss']:.2f} GiB "
                       f"(≥ 0.98, ≤ 20 s, ≤ 2 GiB): {'met' if ok else 'NOT met'}")  # fmt: skip
    for noise in NOISES:
        for fraction in FRACTIONS:
            by = results[(noise, fraction)]
            sel = np.mean([s["acc"] for s in by["selected"]])
            svc = np.mean([s["acc"] for s in by["feature SVC"]])
            rel = max(np.mean([s["acc"] for s in by[m]]) for m in ("factorization", "KP"))
            need = 0.02 if fraction in (0.10, 0.20) else 0.0
            gap = sel - max(svc, rel)
            targets.append(
                f"noise {noise:.0%}, {fraction:.0%}: selected {sel:.3f} vs max(SVC {svc:.3f}, relational "
                f"{rel:.3f}) {gap:+.3f} (need ≥ {need:+.2f}): {'met' if gap >= need else 'NOT met'}"
            )
    for noise in NOISES:
        for fraction, need in ((0.05, 0.70), (0.10, 0.80)):
            by = results[(noise, fraction)]
            rel = max(np.mean([s["acc"] for s in by[m]]) for m in ("factorization", "KP", "selected, no features"))
            targets.append(
                f"no features, noise {noise:.0%}, {fraction:.0%}: best relational-only {rel:.3f} "
                f"(≥ {need:.2f}): {'met' if rel >= need else 'NOT met'}"
            )
    worst = max(float(np.mean([v["ece"] for v in s])) for by in results.values()
                for s in (by["selected"], by["selected, no features"]))  # fmt: skip
    targets.append(
        f"calibration: worst mean ECE of the selected learner {worst:.3f} (≤ 0.05): "
        f"{'met' if worst <= 0.05 else 'NOT met'}"
    )
    targets.append(f"active vs random, 83 × 83 from 5 %: {p_verdict}")
    targets.append(f"active vs random, demo stack set: {d_verdict}")
    print("\n".join(targets))
    if args.record:
        img = REPO / "docs" / "img"
        img.mkdir(parents=True, exist_ok=True)
        plot_curves([("planted 83 × 83 (fixed test set)", fractions, curves),
                     ("demo stack set, 10 objects (untried pairs)", demo_fractions, demo)],
                    img / "active_learning.png")  # fmt: skip
        conf = np.concatenate([c for c, _ in reliability])
        right = np.concatenate([r for _, r in reliability])
        plot_reliability(conf, right, img / "reliability.png")
        command = f"python -m benchmarks.relational --repeats {args.repeats} --curve-repeats {args.curve_repeats}"
        command += " --skip-block --record" if args.skip_block else " --record"
        record(
            "relational",
            f"## Relational learners, model selection, calibration, active learning (issue 13)\n\n"
            f"{stamp(command)} Load average at the start {load:.1f} (2 cores shared); run time "
            f"{time.time() - started:.0f} s. Every method on the same splits.\n\n"
            f"### Noiseless block matrix, 1000 × 1000, 5 % observed, 100,000 held-out cells\n\n{block_table}\n\n"
            f"### Planted stacking matrix with side features (83 objects, data seeds {DATA_SEEDS}, "
            f"{args.repeats} splits each)\n\nAccuracy on every unobserved cell.\n\n{tables['with features']}\n\n"
            f"### The same matrices without features\n\n{tables['without features']}\n\n"
            f"### Objects never observed\n\n{unseen}\n\n"
            f"### Calibration of the selected learner on held-out cells\n\n{calibration}\n\n"
            "![reliability diagram](img/reliability.png)\n\n"
            f"### Speed, 83 × 83 with features (2 cores)\n\n{speeds}\n\n"
            f"### Active vs random selection ({args.curve_repeats} repeats, mean ± std)\n\n"
            f"{planted_curve}\n\n{demo_curve}\n\n![active vs random](img/active_learning.png)\n\n"
            "### Targets\n\n" + "\n".join(f"- {t}" for t in targets),
        )


def part(name: str, repeats: int, save: bool) -> None:
    """One part re-measured alone (after a change that touches only it), in section ``relational_<name>``."""
    load = os.getloadavg()[0]
    result = unseen_objects(repeats) if name == "unseen" else speed()
    print(result)
    if save:
        title = {"unseen": "Objects never observed", "speed": "Speed, 83 × 83 with features (2 cores)"}[name]
        command = f"python -m benchmarks.relational --only {name}"
        command += f" --repeats {repeats} --record" if name == "unseen" else " --record"
        record(
            f"relational_{name}",
            f"### {title}, re-measured alone\n\n{stamp(command)} Load average at the start {load:.1f}. "
            f"Supersedes the table of the same name in the section above.\n\n{result}",
        )


if __name__ == "__main__":
    main()
