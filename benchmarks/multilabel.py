"""Joint SVM against one-vs-rest SVMs on the MULAN benchmarks, and KGHA against standard imputers.

    python -m benchmarks.multilabel [--record] [--quick]

Every method runs in the same process on the MULAN train/test splits (read
from ../shared/data/multilabel, never copied), on the same features:
standardised on the training split (``StandardScaler``; ``with_mean=False``
for the sparse sets, which centring would densify). Prints, per data set,
training and prediction time, micro-, macro- and example-based F1 and Hamming
loss; the Corel5k speed-up beside the paper's Table 4; training time against
the number of labels; KGHA's filled-cell accuracy / RMSE on planted
latent-class tables; and the worker's wide-table model choice.
``--record`` writes docs/benchmarks.md; ``--quick`` skips the slowest
baselines (OvR SVC on tmc2007 and in the label scaling) and uses fewer seeds.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from sklearn.datasets import make_multilabel_classification
from sklearn.experimental import enable_iterative_imputer  # noqa: F401  (registers IterativeImputer)
from sklearn.impute import IterativeImputer, KNNImputer, SimpleImputer
from sklearn.metrics import f1_score, hamming_loss, precision_score, recall_score
from sklearn.multiclass import OneVsRestClassifier
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC, LinearSVC

from benchmarks.common import REPO, mean_std, record, stamp, table
from roar.learners import KGHA, JointSVM
from roar.learners.arff import load_mulan
from roar.learners.datasets import make_latent_class_table

# the shared data folder beside the checkout (a worktree sits one level deeper: the nearest one up wins)
DATA = next(
    (p / "shared" / "data" / "multilabel" for p in REPO.parents if (p / "shared" / "data" / "multilabel").is_dir()),
    REPO.parent / "shared" / "data" / "multilabel",
)
# a fit shorter than this is repeated (every method alike) and its median is reported: one fit of a few
# tens of milliseconds on cores shared with other work measures the scheduler as much as the method
REPEAT_BELOW = 2.0
REPEATS = 5
# issue 26: JointSVM must train this many times faster than OvR SVC on every set with at least MANY_LABELS
# labels, with a micro-F1 no lower than the one recorded before that work (2026-12-15, docs/benchmarks.md)
SPEEDUP_TARGET, MANY_LABELS = 15.0, 40
RECORDED_MICRO = {"medical": 0.727, "enron": 0.602, "corel5k": 0.295}
# name: (ARFF pattern for the split, XML label file, attributes that are not features)
DATASETS = {
    "emotions": ("emotions/emotions-{}.arff", "emotions/emotions.xml", ()),
    "birds": ("birds/birds-{}.arff", "birds/birds.xml", ()),
    # the protein accession number identifies the row; the data's README counts 1,185 features without it
    "genbase": ("genbase/genbase-{}.arff", "genbase/genbase.xml", ("protein",)),
    "medical": ("medical/medical-{}.arff", "medical/medical.xml", ()),
    "enron": ("enron/enron-{}.arff", "enron/enron.xml", ()),
    "tmc2007": ("tmc2007/tmc2007-500-{}.arff", "tmc2007/tmc2007-500.xml", ()),
    "corel5k": ("corel5k/Corel5k-{}-sparse.arff", "corel5k/Corel5k.xml", ()),
}
JOINT, HINGE, SVC_RBF, LINEAR = "JointSVM", "JointSVM (hinge, issue 4 default)", "OvR SVC(RBF)", "OvR LinearSVC"
# the hinge dual keeps the dense n × n kernel: 3.7 GB (plus a float32 copy) at tmc2007's 21,519 samples
HINGE_MAX_SAMPLES = 10_000
# Table 4 of the Joint SVM paper (seed document): Corel5k with 260 tags and its own image features
PAPER_COREL5K = [
    ("independent SVMs (Gaussian)", 6285.11, 117.20, 15.3, 22.1, 18.1),
    ("independent SVMs (polynomial, degree 2)", 4612.23, 147.9, 15.1, 29.7, 20.0),
    ("Joint SVM (Gaussian)", 80.68, 6.92, 40.8, 37.1, 38.9),
    ("Joint SVM (polynomial, degree 2)", 76.48, 9.11, 48.5, 38.0, 42.6),
]


def models(seed: int = 0):
    return {
        JOINT: lambda: JointSVM(random_state=seed),
        HINGE: lambda: JointSVM(loss="hinge", output_kernel="odds_ratio", decoding="transfer", random_state=seed),
        SVC_RBF: lambda: OneVsRestClassifier(SVC(kernel="rbf")),
        LINEAR: lambda: OneVsRestClassifier(LinearSVC()),
    }


def load(name: str, data: Path = DATA):
    """Train and test split of a MULAN set, standardised on the training split."""
    arff, xml, ignore = DATASETS[name]
    train = load_mulan(data / arff.format("train"), data / xml, ignore=ignore)
    test = load_mulan(data / arff.format("test"), data / xml, ignore=ignore)
    scaler = StandardScaler(with_mean=not sp.issparse(train.X)).fit(train.X)
    return scaler.transform(train.X), train.Y.astype(int), scaler.transform(test.X), test.Y.astype(int)


def scores(Y, predicted) -> dict[str, float]:
    return dict(
        micro=f1_score(Y, predicted, average="micro", zero_division=0),
        macro=f1_score(Y, predicted, average="macro", zero_division=0),
        example=f1_score(Y, predicted, average="samples", zero_division=0),
        hamming=hamming_loss(Y, predicted),
        precision=precision_score(Y, predicted, average="micro", zero_division=0),
        recall=recall_score(Y, predicted, average="micro", zero_division=0),
    )


def run(make, X_train, Y_train, X_test, Y_test) -> dict:
    fits = []
    while True:
        model = make()
        started = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # OvR warns about labels always 0 in training, LinearSVC about iterations
            model.fit(X_train, Y_train)
        fits.append(time.perf_counter() - started)
        if fits[0] >= REPEAT_BELOW or len(fits) == REPEATS:
            break
    fitted = time.perf_counter()
    predicted = model.predict(X_test)
    result = dict(
        train=float(np.median(fits)), predict=time.perf_counter() - fitted, fits=len(fits), **scores(Y_test, predicted)
    )
    if isinstance(model, JointSVM) and model.loss == "squared":
        width = f", γ = {model.gamma_:.2g}" if model.gamma_ else ""
        result["chosen"] = f"{model.kernel_}{width}, C = {model.C_:.2g}, at least one label: {model.at_least_one_}"
    return result


def evaluate(name: str, skip: set[str], data: Path = DATA) -> tuple[dict[str, dict], int]:
    """Every method on one set, and the set's number of labels."""
    X_train, Y_train, X_test, Y_test = load(name, data)
    raw = {}
    for method, make in models().items():
        if method in skip or (method == HINGE and X_train.shape[0] > HINGE_MAX_SAMPLES):
            continue
        raw[method] = run(make, X_train, Y_train, X_test, Y_test)
        r = raw[method]
        print(f"  {name:9s} {method:34s} train {r['train']:8.2f} s  micro-F1 {r['micro']:.3f}", flush=True)
    return raw, Y_train.shape[1]


def results_table(all_raw: dict[str, dict[str, dict]]) -> str:
    rows = []
    for name, raw in all_raw.items():
        for method, r in raw.items():
            rows.append(
                [
                    name,
                    method,
                    f"{r['micro']:.3f}",
                    f"{r['macro']:.3f}",
                    f"{r['example']:.3f}",
                    f"{r['hamming']:.4f}",
                    f"{r['train']:.2f} s",
                    f"{r['predict']:.2f} s",
                ]
            )
    header = ["data set", "method", "micro-F1", "macro-F1", "example-F1", "Hamming loss", "train", "predict"]
    return table(header, rows)


def chosen_table(all_raw: dict[str, dict[str, dict]]) -> str:
    rows = [[name, raw[JOINT]["chosen"]] for name, raw in all_raw.items() if JOINT in raw]
    return table(["data set", "JointSVM: input kernel, RBF width, C and decoding chosen by leave-one-out"], rows)


def speed_targets(all_raw: dict[str, dict[str, dict]], n_labels: dict[str, int]) -> tuple[str, list[str]]:
    """JointSVM's training speed-up over OvR SVC per set, and issue 26's target on the sets with many labels."""
    rows, lines = [], []
    for name, raw in all_raw.items():
        if JOINT not in raw or SVC_RBF not in raw:
            continue
        ratio = raw[SVC_RBF]["train"] / raw[JOINT]["train"]
        rows.append([name, str(n_labels[name]), f"{raw[JOINT]['train']:.3f} s", f"{raw[SVC_RBF]['train']:.2f} s",
                     f"{ratio:.1f}×", f"{raw[JOINT]['fits']} / {raw[SVC_RBF]['fits']}"])  # fmt: skip
        if n_labels[name] >= MANY_LABELS:
            floor = RECORDED_MICRO.get(name)
            f1_ok = floor is None or round(raw[JOINT]["micro"], 3) >= floor
            lines.append(
                f"{name} ({n_labels[name]} labels): JointSVM trains {ratio:.1f}× faster than OvR SVC (target ≥ "
                f"{SPEEDUP_TARGET:.0f}×): {'met' if ratio >= SPEEDUP_TARGET else 'NOT met'}; micro-F1 "
                f"{raw[JOINT]['micro']:.3f} vs {floor} recorded before: {'met' if f1_ok else 'NOT met'}"
            )
    header = ["data set", "labels", "JointSVM train", "OvR SVC(RBF) train", "speed-up", "fits timed (JointSVM / SVC)"]
    return table(header, rows), lines


def micro_targets(all_raw: dict[str, dict[str, dict]]) -> list[str]:
    lines = []
    for name, raw in all_raw.items():
        baselines = {m: raw[m]["micro"] for m in (SVC_RBF, LINEAR) if m in raw}
        if JOINT not in raw or not baselines:
            continue
        best = max(baselines, key=baselines.get)
        ok = raw[JOINT]["micro"] >= baselines[best]
        lines.append(
            f"{name}: JointSVM micro-F1 {raw[JOINT]['micro']:.3f} vs the better baseline ({best}) "
            f"{baselines[best]:.3f}: " + ("met" if ok else "NOT met")
        )
    return lines


def corel5k_section(raw: dict[str, dict]) -> tuple[str, list[str]]:
    rows = [
        [f"paper: {m}", f"{train:.2f} s", f"{test:.2f} s", f"{p:.1f}", f"{r:.1f}", f"{f:.1f}", "", ""]
        for m, train, test, p, r, f in PAPER_COREL5K
    ]
    for method, r in raw.items():
        rows.append(
            [
                f"ours: {method}",
                f"{r['train']:.2f} s",
                f"{r['predict']:.2f} s",
                f"{100 * r['precision']:.1f}",
                f"{100 * r['recall']:.1f}",
                f"{100 * r['micro']:.1f}",
                f"{100 * r['macro']:.1f}",
                f"{100 * r['example']:.1f}",
            ]
        )
    header = ["method", "train", "test", "P (%)", "R (%)", "F1 (%)", "macro-F1 (%)", "example-F1 (%)"]
    targets = []
    if SVC_RBF in raw:
        speedup = raw[SVC_RBF]["train"] / raw[JOINT]["train"]
        targets.append(
            f"corel5k: JointSVM trains {speedup:.0f}× faster than OvR SVC (target ≥ 50×; the paper: "
            f"{PAPER_COREL5K[0][1] / PAPER_COREL5K[2][1]:.0f}×): " + ("met" if speedup >= 50 else "NOT met")
        )
        ok = raw[JOINT]["micro"] >= raw[SVC_RBF]["micro"]
        targets.append(
            f"corel5k: micro-F1 {raw[JOINT]['micro']:.3f} vs OvR SVC {raw[SVC_RBF]['micro']:.3f}: "
            + ("met" if ok else "NOT met")
        )
    return table(header, rows), targets


def synthetic(n_labels: int):
    X, Y = make_multilabel_classification(
        n_samples=5000, n_features=200, n_classes=n_labels, n_labels=3, random_state=0
    )
    scaler = StandardScaler().fit(X[:4000])
    return scaler.transform(X[:4000]), Y[:4000], scaler.transform(X[4000:]), Y[4000:]


def label_scaling(counts, with_svc: bool) -> tuple[str, str]:
    rows, times = [], []
    for n_labels in counts:
        data = synthetic(n_labels)
        joint = run(models()[JOINT], *data)
        svc = run(models()[SVC_RBF], *data) if with_svc else None
        rows.append(
            [
                str(n_labels),
                f"{joint['train']:.2f} s",
                f"{joint['micro']:.3f}",
                f"{svc['train']:.1f} s" if svc else "—",
                f"{svc['micro']:.3f}" if svc else "—",
                f"{svc['train'] / joint['train']:.0f}×" if svc else "—",
            ]
        )
        times.append(joint["train"])
        ovr = f", OvR SVC {svc['train']:.1f} s" if svc else ""
        print(f"  {n_labels} labels: JointSVM {joint['train']:.2f} s{ovr}", flush=True)
    header = ["labels", "JointSVM train", "JointSVM micro-F1", "OvR SVC(RBF) train", "OvR SVC micro-F1", "speed-up"]
    growth = times[-1] / times[0]
    labels = counts[-1] / counts[0]
    target = (
        f"label scaling: {labels:.0f}× the labels cost JointSVM {growth:.1f}× the training time "
        "(target: far slower than linear): " + ("met" if growth <= labels / 5 else "NOT met")
    )
    return table(header, rows), target


# ---------------------------------------------------------------- KGHA
def one_hot(data):
    blocks, spans = [], []
    for j in range(data.table.shape[1]):
        column = data.table[:, j]
        if data.categorical[j]:
            cats = sorted({v for v in column if v is not None})
            block = np.full((len(column), len(cats)), np.nan)
            for i, v in enumerate(column):
                if v is not None:
                    block[i] = 0.0
                    block[i, cats.index(v)] = 1.0
            spans.append((j, cats))
        else:
            block = np.array([[np.nan if v is None else float(v)] for v in column])
            spans.append((j, None))
        blocks.append(block)
    return np.hstack(blocks), spans


def ordinal(data):
    columns, spans = [], []
    for j in range(data.table.shape[1]):
        column = data.table[:, j]
        if data.categorical[j]:
            cats = sorted({v for v in column if v is not None})
            columns.append([np.nan if v is None else float(cats.index(v)) for v in column])
            spans.append((j, cats))
        else:
            columns.append([np.nan if v is None else float(v) for v in column])
            spans.append((j, None))
    return np.column_stack(columns), spans


def decode_one_hot(M, spans, data):
    out, c = data.table.copy(), 0
    for j, cats in spans:
        width = len(cats) if cats else 1
        for i in range(len(out)):
            if out[i, j] is None:
                out[i, j] = cats[int(np.argmax(M[i, c : c + width]))] if cats else float(M[i, c])
        c += width
    return out


def decode_ordinal(M, spans, data):
    out = data.table.copy()
    for c, (j, cats) in enumerate(spans):
        for i in range(len(out)):
            if out[i, j] is None:
                out[i, j] = cats[int(np.clip(np.rint(M[i, c]), 0, len(cats) - 1))] if cats else float(M[i, c])
    return out


def score(filled, data):
    holes = np.array([[v is None for v in row] for row in data.table])
    cat = np.argwhere(holes & data.categorical[None, :])
    con = np.argwhere(holes & ~data.categorical[None, :])
    accuracy = np.mean([filled[i, j] == data.complete[i, j] for i, j in cat])
    rmse = np.sqrt(np.mean([(float(filled[i, j]) - float(data.complete[i, j])) ** 2 for i, j in con]))
    return accuracy, rmse


def kgha(seeds: int):
    methods = ["KGHA", "column mode / mean", "KNNImputer", "IterativeImputer (one-hot)", "IterativeImputer (ordinal)"]
    rows, wins = [], []
    for rate in (0.10, 0.20, 0.40):
        results = {m: ([], []) for m in methods}
        for seed in range(seeds):
            data = make_latent_class_table(300, 12, 6, missing=rate, random_state=seed)
            encoded, spans = one_hot(data)
            codes, ord_spans = ordinal(data)
            filled = {
                "KGHA": KGHA(random_state=seed).fit(data.table).complete()[0],
                "column mode / mean": decode_one_hot(SimpleImputer().fit_transform(encoded), spans, data),
                "KNNImputer": decode_one_hot(KNNImputer().fit_transform(encoded), spans, data),
            }
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # convergence warnings
                filled["IterativeImputer (one-hot)"] = decode_one_hot(
                    IterativeImputer(random_state=seed).fit_transform(encoded), spans, data
                )
                filled["IterativeImputer (ordinal)"] = decode_ordinal(
                    IterativeImputer(random_state=seed).fit_transform(codes), ord_spans, data
                )
            for name, values in filled.items():
                accuracy, rmse = score(values, data)
                results[name][0].append(accuracy)
                results[name][1].append(rmse)
        for name in methods:
            rows.append([f"{rate:.0%}", name, mean_std(results[name][0]), mean_std(results[name][1])])
        best_acc = max(np.mean(results[m][0]) for m in methods)
        best_rmse = min(np.mean(results[m][1]) for m in methods)
        wins.append(
            (
                rate,
                np.mean(results["KGHA"][0]) >= best_acc,
                np.mean(results["KGHA"][1]) <= best_rmse,
                np.mean(results["KGHA"][0]) - max(np.mean(results[m][0]) for m in methods[1:]),
                min(np.mean(results[m][1]) for m in methods[1:]) - np.mean(results["KGHA"][1]),
            )
        )
    return table(["missing", "method", "categorical accuracy", "continuous RMSE"], rows), wins


# ---------------------------------------------------------------- the worker's wide tables
def wide_table(seed: int = 0, missing: float = 0.2) -> tuple[str, str]:
    """The worker's attribute-table model choice (issue 10) on a planted table of numeric and boolean columns.

    300 objects from 5 latent classes: 8 numeric columns (class mean plus
    noise) and 10 boolean ones (on for a random subset of the classes, 5 % of
    the cells flipped); 20 % of all cells are hidden. Reports the worker's
    held-out scores and choice, and each candidate's accuracy on the hidden
    boolean cells.
    """
    from roar.worker.refit import Limits, WideTable, _wide_candidates, refit_wide

    n, n_numeric, n_boolean, n_classes = 300, 8, 10, 5
    data = make_latent_class_table(n, 0, n_numeric, n_classes, missing=0.0, random_state=seed)
    rng = np.random.default_rng(seed)
    rule = rng.random((n_classes, n_boolean)) < 0.5
    booleans = rule[data.classes] ^ (rng.random((n, n_boolean)) < 0.05)
    complete = np.hstack([data.complete, booleans.astype(object)])
    values = complete.copy()
    hidden = rng.random(values.shape) < missing
    values[hidden] = None
    categorical = np.array([False] * n_numeric + [True] * n_boolean)
    columns = [f"x{j}" for j in range(n_numeric)] + [f"b{j}" for j in range(n_boolean)]
    wide = WideTable(list(range(n)), columns, values, categorical, np.zeros(values.shape, dtype=bool))
    started = time.perf_counter()
    result = refit_wide(wide, Limits(), seed=seed)
    seconds = time.perf_counter() - started
    cells = np.argwhere(hidden & categorical[None, :])
    rows = []
    for name, fill in _wide_candidates(wide).items():
        filled, _ = fill(values, categorical)
        accuracy = np.mean([filled[i, j] == complete[i, j] for i, j in cells])
        held_out = result.metrics["held_out_score"].get(name)
        held = f"{held_out:.3f}" if isinstance(held_out, float) else str(held_out)
        rows.append([name, held, f"{accuracy:.3f}", "chosen" if name == result.learner else ""])
    summary = f"refit_wide chose {result.learner} in {seconds:.2f} s ({len(cells)} hidden boolean cells)"
    return table(["candidate", "worker's held-out score", "hidden boolean cells right", ""], rows), summary


def speed_only(names: list[str], data: Path, save: bool) -> None:
    """JointSVM against OvR SVC on the named sets alone, in one process: the speed-up of issue 26 and its F1 floor."""
    started, load0 = time.time(), os.getloadavg()[0]
    all_raw, n_labels = {}, {}
    for name in names:
        X_train, Y_train, X_test, Y_test = load(name, data)
        n_labels[name] = Y_train.shape[1]
        all_raw[name] = {method: run(models()[method], X_train, Y_train, X_test, Y_test) for method in (JOINT, SVC_RBF)}
        for method, r in all_raw[name].items():
            print(f"  {name:9s} {method:34s} train {r['train']:8.3f} s  micro-F1 {r['micro']:.3f}", flush=True)
    speeds, lines = speed_targets(all_raw, n_labels)
    print(speeds + "\n" + "\n".join(lines))
    if save:
        command = f"python -m benchmarks.multilabel --sets {','.join(names)} --record"
        record(
            "multilabel_speed",
            f"### Training speed-up over OvR SVC on the sets with ≥ {MANY_LABELS} labels, measured alone (issue 26)\n\n"
            f"{stamp(command)} Load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end; run time "
            f"{time.time() - started:.0f} s. A fit shorter than {REPEAT_BELOW:.0f} s is repeated {REPEATS} times, for "
            "both methods alike, and its median is shown.\n\n" + speeds + "\n\n" + "\n".join(f"- {t}" for t in lines),
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--record", action="store_true", help="write the results into docs/benchmarks.md")
    parser.add_argument("--quick", action="store_true", help="skip the slowest baselines, fewer seeds")
    parser.add_argument("--data", type=Path, default=DATA,
                        help=f"the folder of MULAN's ARFF and XML files (default: {DATA})")  # fmt: skip
    parser.add_argument("--sets", help="comma-separated MULAN sets: only their JointSVM and OvR SVC speed-up, "
                        "recorded in a section of its own (multilabel_speed)")  # fmt: skip
    args = parser.parse_args()
    if args.sets:
        return speed_only(args.sets.split(","), args.data, args.record)
    missing = [name for name, (arff, xml, _) in DATASETS.items()
               if not (args.data / arff.format("train")).is_file() or not (args.data / xml).is_file()]  # fmt: skip
    if missing:
        parser.error(f"MULAN files of {', '.join(missing)} not found in {args.data}: pass --data with the folder "
                     "that holds them (the public MULAN repository's train/test ARFF and XML files)")  # fmt: skip
    started, load_before = time.time(), os.getloadavg()
    all_raw, n_labels = {}, {}
    for name in DATASETS:
        skip = {SVC_RBF} if args.quick and name == "tmc2007" else set()
        all_raw[name], n_labels[name] = evaluate(name, skip, args.data)
    results, chosen = results_table(all_raw), chosen_table(all_raw)
    speeds, speed_lines = speed_targets(all_raw, n_labels)
    print("MULAN train/test splits\n" + results + "\n\n" + chosen + "\n\n" + speeds + "\n", flush=True)
    corel, corel_targets = corel5k_section(all_raw["corel5k"])
    print("Corel5k beside the paper's Table 4\n" + corel + "\n", flush=True)
    counts = (10, 50, 150, 300)
    scaling, scaling_target = label_scaling(counts, with_svc=not args.quick)
    print("Training time against the number of labels\n" + scaling + "\n", flush=True)
    imputation, wins = kgha(2 if args.quick else 5)
    print("KGHA on planted latent-class tables (300 × 18)\n" + imputation + "\n", flush=True)
    wide, wide_summary = wide_table()
    print("Worker wide-table model choice\n" + wide + "\n" + wide_summary + "\n", flush=True)
    targets = [*speed_lines, *micro_targets(all_raw), *corel_targets, scaling_target]
    for rate, acc_ok, rmse_ok, acc_gap, rmse_gap in wins:
        targets.append(
            f"KGHA best at {rate:.0%} missing: accuracy {'met' if acc_ok else 'NOT met'} ({acc_gap:+.3f} vs the best "
            f"baseline), RMSE {'met' if rmse_ok else 'NOT met'} ({rmse_gap:+.3f} lower than the best baseline)"
        )
    print("\n".join(targets))
    load_after = os.getloadavg()
    if args.record:
        record(
            "multilabel",
            f"## Joint SVM and KGHA (issues 4 and 14)\n\n{stamp('python -m benchmarks.multilabel --record')}\n"
            f"Run time {time.time() - started:.0f} s; load average {load_before[0]:.1f} at the start, "
            f"{load_after[0]:.1f} at the end (2 cores shared with other work: timings are wall clock). "
            "Features standardised on the training split for every method (`with_mean=False` for the sparse "
            "sets: medical, enron, tmc2007, corel5k); OvR baselines are scikit-learn's defaults (SVC: RBF, C = 1, "
            "gamma 'scale'); JointSVM is the default `JointSVM(random_state=0)`, the same settings on every set. "
            f"The hinge row (issue 4's default) is skipped above {HINGE_MAX_SAMPLES:,} training samples, where its "
            "dense kernel does not fit in memory.\n\n"
            f"### MULAN train/test splits\n\n{results}\n\n{chosen}\n\n"
            f"### Training speed-up over OvR SVC (issue 26)\n\nA fit shorter than {REPEAT_BELOW:.0f} s is repeated "
            f"{REPEATS} times, for every method alike, and its median is shown (the fits column).\n\n{speeds}\n\n"
            "### Corel5k beside the paper's Table 4\n\nThe paper's Corel5k has 260 tags and its own image features "
            "(DenseSiftV3H1 + RgbV3H1, chosen on the data); MULAN's has 374 labels and 499 binary region-cluster "
            "features, so the numbers are not comparable one to one. Our P / R / F1 are micro-averaged; the paper "
            "does not say how it averages.\n\n"
            f"{corel}\n\n"
            "### Training time against the number of labels\n\n`make_multilabel_classification(n_samples=5000, "
            f"n_features=200, n_classes=T, n_labels=3, random_state=0)`, 4000 / 1000.\n\n{scaling}\n\n"
            "### KGHA: filling a planted latent-class table (300 objects, 12 categorical + 6 continuous, "
            f"{2 if args.quick else 5} seeds)\n\n{imputation}\n\n"
            "### The worker's wide-table model choice (issue 10)\n\n300 objects, 8 numeric and 10 boolean "
            f"columns, 20 % of the cells hidden (`wide_table` in the benchmark).\n\n{wide}\n\n{wide_summary}.\n\n"
            "### Targets\n\n" + "\n".join(f"- {t}" for t in targets),
        )


if __name__ == "__main__":
    main()
