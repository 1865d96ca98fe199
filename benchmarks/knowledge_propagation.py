"""Knowledge Propagation on a planted 83-object stacking matrix, against feature baselines.

    python -m benchmarks.knowledge_propagation [--repeats 10] [--record]

Same splits for every method. Prints accuracy per training fraction (mean ±
std over repeats), cold-start accuracy, active vs random learning curves, and
speed/memory figures; ``--record`` writes them into docs/benchmarks.md and the
learning-curve plot into docs/img/kp_learning_curves.png.

The matrix is generated with data seed 2026; KnowledgePropagation's defaults
were chosen on data seed 0, so the figures are not tuned to this matrix.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from benchmarks.common import REPO, mean_std, record, stamp, table
from roar.learners import KnowledgePropagation
from roar.learners.datasets import make_stacking_matrix

FRACTIONS = (0.01, 0.02, 0.05, 0.10, 0.20, 0.50)
DATA_SEED = 2026


def svc_accuracy(features: np.ndarray, pairs: np.ndarray, y: np.ndarray, train, test) -> float:
    X = np.hstack([features[pairs[:, 0]], features[pairs[:, 1]]])
    scaler = StandardScaler().fit(X[train])
    if len(np.unique(y[train])) < 2:
        return float((y[test] == y[train][0]).mean())
    model = SVC(kernel="rbf", C=10.0, gamma="scale").fit(scaler.transform(X[train]), y[train])
    return float((model.predict(scaler.transform(X[test])) == y[test]).mean())


def most_frequent(y: np.ndarray, train, test) -> float:
    values, counts = np.unique(y[train], return_counts=True)
    return float((y[test] == values[np.argmax(counts)]).mean())


def accuracy_table(repeats: int):
    data = make_stacking_matrix(83, noise=0.05, random_state=DATA_SEED)
    pairs, y = data.pairs(), data.effect.ravel()
    features = {i: data.basic_features[i] for i in range(83)}
    rows, raw = [], {}
    for fraction in FRACTIONS:
        scores: dict[str, list[float]] = {"kp": [], "svc_basic": [], "svc_afford": [], "mf": []}
        for rep in range(repeats):
            order = np.random.default_rng(rep).permutation(len(pairs))
            n_train = max(round(fraction * len(pairs)), 2)
            train, test = order[:n_train], order[n_train:]
            kp = KnowledgePropagation(random_state=rep).fit(pairs[train], y[train], features, features)
            scores["kp"].append(float((kp.predict(pairs[test]) == y[test]).mean()))
            scores["svc_basic"].append(svc_accuracy(data.basic_features, pairs, y, train, test))
            scores["svc_afford"].append(svc_accuracy(data.affordance_features, pairs, y, train, test))
            scores["mf"].append(most_frequent(y, train, test))
        raw[fraction] = scores
        kp_mean, svc_mean = np.mean(scores["kp"]), np.mean(scores["svc_basic"])
        rows.append(
            [
                f"{fraction:.0%}",
                mean_std(scores["kp"]),
                mean_std(scores["svc_basic"]),
                mean_std(scores["svc_afford"]),
                mean_std(scores["mf"]),
                f"{kp_mean - svc_mean:+.3f}",
            ]
        )
    header = [
        "train",
        "KnowledgePropagation",
        "SVC(RBF) basic features",
        "SVC(RBF) affordance features",
        "most frequent",
        "KP − basic SVC",
    ]
    return table(header, rows), raw


def cold_start(repeats: int) -> str:
    """Objects with no observed interaction at all, predicted from side features only."""
    data = make_stacking_matrix(83, noise=0.05, random_state=DATA_SEED)
    pairs, y = data.pairs(), data.effect.ravel()
    features = {i: data.basic_features[i] for i in range(83)}
    kp_acc, svc_acc, mf_acc = [], [], []
    for rep in range(repeats):
        rng = np.random.default_rng(100 + rep)
        cold = set(rng.choice(83, 8, replace=False).tolist())
        involves = np.array([a in cold or b in cold for a, b in pairs])
        train = np.flatnonzero(~involves & (rng.random(len(pairs)) < 0.10))
        test = np.flatnonzero(involves)
        kp = KnowledgePropagation(random_state=rep).fit(pairs[train], y[train], features, features)
        kp_acc.append(float((kp.predict(pairs[test]) == y[test]).mean()))
        svc_acc.append(svc_accuracy(data.basic_features, pairs, y, train, test))
        mf_acc.append(most_frequent(y, train, test))
    return table(
        ["cells of 8 unseen objects (10% of the other pairs observed)", "accuracy"],
        [
            ["KnowledgePropagation (side features)", mean_std(kp_acc)],
            ["SVC(RBF) basic features", mean_std(svc_acc)],
            ["most frequent", mean_std(mf_acc)],
        ],
    )


def learning_curves(repeats: int, steps: int = 24):
    """Active (lowest confidence first) vs random selection, from a random 1% start, batches of 1%."""
    data = make_stacking_matrix(83, noise=0.05, random_state=DATA_SEED)
    pairs, y = data.pairs(), data.effect.ravel()
    features = {i: data.basic_features[i] for i in range(83)}
    names = np.arange(83)
    batch = round(0.01 * len(pairs))
    curves = {"active": np.zeros((repeats, steps + 1)), "random": np.zeros((repeats, steps + 1))}
    for rep in range(repeats):
        rng = np.random.default_rng(200 + rep)
        order = rng.permutation(len(pairs))
        test = order[: len(pairs) // 5]  # a fixed test set that is never selected
        pool = order[len(pairs) // 5 :]
        start = pool[:batch]
        for strategy in curves:
            chosen = list(start)
            remaining = [i for i in pool if i not in set(chosen)]
            srng = np.random.default_rng(300 + rep)
            for step in range(steps + 1):
                kp = KnowledgePropagation(random_state=rep).fit(pairs[chosen], y[chosen], features, features)
                curves[strategy][rep, step] = float((kp.predict(pairs[test]) == y[test]).mean())
                if step == steps:
                    break
                if strategy == "random":
                    picks = srng.choice(len(remaining), batch, replace=False)
                    new = [remaining[i] for i in picks]
                else:
                    candidates = [(names[pairs[i, 0]], names[pairs[i, 1]]) for i in remaining]
                    wanted = set(kp.suggest(batch, candidates=candidates))
                    new = [i for i in remaining if (pairs[i, 0], pairs[i, 1]) in wanted]
                chosen += new
                taken = set(new)
                remaining = [i for i in remaining if i not in taken]
    fractions = (1 + np.arange(steps + 1)) * batch / len(pairs)
    return fractions, curves


def plot_curves(fractions, curves, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, values in curves.items():
        mean, std = values.mean(axis=0), values.std(axis=0)
        ax.plot(fractions * 100, mean, label=f"{name} selection")
        ax.fill_between(fractions * 100, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("observed cells (% of 83×83)")
    ax.set_ylabel("accuracy on held-out cells")
    ax.set_title("Knowledge Propagation: active vs random learning")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


SPEED_SCRIPT = r"""
import json, os, resource, sys, time
import numpy as np
from roar.learners import KnowledgePropagation
from roar.learners.datasets import make_stacking_matrix
n, fraction = int(sys.argv[1]), float(sys.argv[2])
data = make_stacking_matrix(n, noise=0.05, random_state=2026)
pairs, y = data.pairs(), data.effect.ravel()
features = {i: data.basic_features[i] for i in range(n)}
order = np.random.default_rng(0).permutation(len(pairs))
n_train = int(fraction * len(pairs))
train, missing = order[:n_train], order[n_train:]
KnowledgePropagation(random_state=0).fit(pairs[:50], y[:50])  # compile (numba cache) outside the timing
t0, c0 = time.perf_counter(), time.process_time()
model = KnowledgePropagation(random_state=0, warm_start=True).fit(pairs[train], y[train], features, features)
t1 = time.perf_counter()
predicted = model.predict(pairs[missing])
t2, c2 = time.perf_counter(), time.process_time()
cold_sweeps = model.n_sweeps_
more = order[: n_train + int(0.01 * len(pairs))]
t3 = time.perf_counter()
model.fit(pairs[more], y[more], features, features)
t4 = time.perf_counter()
cold = KnowledgePropagation(random_state=0).fit(pairs[more], y[more], features, features)
t5 = time.perf_counter()
print(json.dumps(dict(
    n=n, fraction=fraction, train=int(n_train), missing=int(len(missing)), coupling=model.coupling_,
    fit=t1 - t0, predict=t2 - t1, cpu=c2 - c0, load=os.getloadavg()[0],
    accuracy=float((predicted == y[missing]).mean()),
    sweeps=cold_sweeps, sweep_seconds=[s.seconds_per_sweep for s in model.solutions_],
    refit_warm=t4 - t3, refit_warm_sweeps=model.n_sweeps_, refit_cold=t5 - t4, refit_cold_sweeps=cold.n_sweeps_,
    peak_rss_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
)))
"""


def speed() -> str:
    rows = []
    for n, fraction in ((83, 0.10), (83, 0.50), (1000, 0.05)):
        done = subprocess.run(
            [sys.executable, "-c", SPEED_SCRIPT, str(n), str(fraction)],
            capture_output=True,
            text=True,
            check=True,
            cwd=REPO,
        )
        r = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append(
            [
                f"{n}×{n}, {fraction:.0%} observed ({r['train']} cells)",
                r["coupling"],
                f"{r['fit'] + r['predict']:.2f} s",
                f"{r['cpu']:.2f} s",
                f"{r['load']:.1f}",
                f"{r['predict']:.2f} s ({r['missing']} cells)",
                f"{r['accuracy']:.3f}",
                str(r["sweeps"]),
                f"{1000 * float(np.mean(r['sweep_seconds'])):.1f} ms",
                f"{r['refit_warm']:.2f} s / {r['refit_warm_sweeps']} sweeps",
                f"{r['refit_cold']:.2f} s / {r['refit_cold_sweeps']} sweeps",
                f"{r['peak_rss_gib']:.2f} GiB",
            ]
        )
    header = [
        "problem",
        "coupling",
        "fit + predict all missing",
        "of it on the CPU",
        "load average at the end",
        "of which predict",
        "accuracy",
        "solver sweeps",
        "time per sweep",
        "refit +1% warm",
        "refit +1% cold",
        "peak memory",
    ]
    return table(header, rows)


def speed_alone(save: bool) -> None:
    """The speed table re-measured alone (after a solver change), in section ``knowledge_propagation_speed``."""
    result = speed()
    print(result)
    if save:
        record(
            "knowledge_propagation_speed",
            "### Knowledge Propagation: speed and memory (2 cores), re-measured alone\n\n"
            f"{stamp('python -m benchmarks.knowledge_propagation --only speed --record')} Supersedes the speed "
            "table of the section above; wall time is what the load leaves, the CPU column is the process's own "
            f"time.\n\n{result}",
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--record", action="store_true", help="write the results into docs/benchmarks.md")
    parser.add_argument("--only", choices=("speed",), help="run one part alone, recorded in a section of its own")
    args = parser.parse_args()
    if args.only:
        return speed_alone(args.record)
    started = time.time()
    accuracy, raw = accuracy_table(args.repeats)
    print("Accuracy on the unobserved cells\n" + accuracy + "\n", flush=True)
    cold = cold_start(args.repeats)
    print("Cold start\n" + cold + "\n", flush=True)
    fractions, curves = learning_curves(args.repeats)
    curve_rows = [
        [
            f"{f:.0%}",
            mean_std(curves["active"][:, i]),
            mean_std(curves["random"][:, i]),
            f"{curves['active'][:, i].mean() - curves['random'][:, i].mean():+.3f}",
        ]
        for i, f in enumerate(fractions)
        if i % 3 == 0 or i == len(fractions) - 1
    ]
    curve_table = table(["observed", "active", "random", "active − random"], curve_rows)
    print("Active vs random learning\n" + curve_table + "\n", flush=True)
    speeds = speed()
    print("Speed and memory\n" + speeds, flush=True)
    targets = []
    for fraction in FRACTIONS:
        if fraction >= 0.02:
            gap = np.mean(raw[fraction]["kp"]) - np.mean(raw[fraction]["svc_basic"])
            targets.append(f"KP ≥ basic SVC at {fraction:.0%}: {'met' if gap >= 0 else 'NOT met'} ({gap:+.3f})")
    late = [i for i, f in enumerate(fractions) if f >= 0.10 - 1e-9]
    wins = sum(curves["active"][:, i].mean() > curves["random"][:, i].mean() for i in late)
    targets.append(f"active > random from 10% on: {wins}/{len(late)} curve points")
    print("\n".join(targets))
    if args.record:
        plot = REPO / "docs" / "img" / "kp_learning_curves.png"
        plot_curves(fractions, curves, plot)
        record(
            "knowledge_propagation",
            f"## Knowledge Propagation (issue 3)\n\n{stamp('python -m benchmarks.knowledge_propagation --record')}\n"
            f"Planted 83-object stacking matrix (data seed {DATA_SEED}, 5 % label noise), {args.repeats} repeats, "
            f"same splits for every method. Run time {time.time() - started:.0f} s.\n\n"
            f"### Accuracy on the unobserved cells\n\n{accuracy}\n\n### Cold start\n\n{cold}\n\n"
            f"### Active vs random selection (batches of 1 %, fixed 20 % test set)\n\n{curve_table}\n\n"
            f"![learning curves](img/kp_learning_curves.png)\n\n### Speed and memory (2 cores)\n\n{speeds}\n\n"
            "### Targets\n\n" + "\n".join(f"- {t}" for t in targets),
        )


if __name__ == "__main__":
    main()
