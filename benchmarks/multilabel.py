"""Joint SVM against one-vs-rest SVMs, and KGHA against standard imputers.

    python -m benchmarks.multilabel [--record] [--quick]

Prints training/prediction time, micro-F1, macro-F1 and Hamming loss on the
MULAN emotions train/test split (read from ../shared/data, never copied) and
on a synthetic 150-label problem, training time against the number of labels,
and KGHA's filled-cell accuracy / RMSE on planted latent-class tables with 10,
20 and 40 % of the cells missing. ``--record`` writes docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from sklearn.datasets import make_multilabel_classification
from sklearn.experimental import enable_iterative_imputer  # noqa: F401  (registers IterativeImputer)
from sklearn.impute import IterativeImputer, KNNImputer, SimpleImputer
from sklearn.metrics import f1_score, hamming_loss
from sklearn.multiclass import OneVsRestClassifier
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC, LinearSVC

from benchmarks.common import REPO, mean_std, record, stamp, table
from roar.learners import KGHA, JointSVM
from roar.learners.datasets import load_mulan, make_latent_class_table

EMOTIONS = REPO.parent / "shared" / "data" / "multilabel" / "emotions"


def models(seed: int = 0):
    return {
        "JointSVM": lambda: JointSVM(random_state=seed),
        "JointSVM (linear output kernel)": lambda: JointSVM(output_kernel="linear", random_state=seed),
        "OvR SVC(RBF)": lambda: OneVsRestClassifier(SVC(kernel="rbf")),
        "OvR LinearSVC": lambda: OneVsRestClassifier(LinearSVC()),
    }


def evaluate(X_train, Y_train, X_test, Y_test, names=None):
    rows, raw = [], {}
    for name, make in models().items():
        if names is not None and name not in names:
            continue
        model = make()
        started = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # OvR warns about labels that are always 0 in training
            model.fit(X_train, Y_train)
        fitted = time.perf_counter()
        predicted = model.predict(X_test)
        done = time.perf_counter()
        raw[name] = dict(
            train=fitted - started,
            predict=done - fitted,
            micro=f1_score(Y_test, predicted, average="micro", zero_division=0),
            macro=f1_score(Y_test, predicted, average="macro", zero_division=0),
            hamming=hamming_loss(Y_test, predicted),
        )
        r = raw[name]
        rows.append(
            [
                name,
                f"{r['train']:.2f} s",
                f"{r['predict']:.2f} s",
                f"{r['micro']:.3f}",
                f"{r['macro']:.3f}",
                f"{r['hamming']:.4f}",
            ]
        )
    return table(["method", "train", "predict", "micro-F1", "macro-F1", "Hamming loss"], rows), raw


def emotions():
    X_train, Y_train, _ = load_mulan(EMOTIONS / "emotions-train.arff", EMOTIONS / "emotions.xml")
    X_test, Y_test, _ = load_mulan(EMOTIONS / "emotions-test.arff", EMOTIONS / "emotions.xml")
    scaler = StandardScaler().fit(X_train)
    return evaluate(scaler.transform(X_train), Y_train, scaler.transform(X_test), Y_test)


def synthetic(n_labels: int, names=None):
    X, Y = make_multilabel_classification(
        n_samples=5000, n_features=200, n_classes=n_labels, n_labels=3, random_state=0
    )
    scaler = StandardScaler().fit(X[:4000])
    return evaluate(scaler.transform(X[:4000]), Y[:4000], scaler.transform(X[4000:]), Y[4000:], names)


def label_scaling(counts, with_svc: bool):
    rows = []
    names = {"JointSVM", "OvR SVC(RBF)"} if with_svc else {"JointSVM"}
    for n_labels in counts:
        _, raw = synthetic(n_labels, names)
        joint = raw["JointSVM"]["train"]
        svc = raw.get("OvR SVC(RBF)", {}).get("train")
        rows.append(
            [str(n_labels), f"{joint:.2f} s", f"{svc:.1f} s" if svc else "—", f"{svc / joint:.0f}×" if svc else "—"]
        )
        print(f"  {n_labels} labels: JointSVM {joint:.2f} s" + (f", OvR SVC {svc:.1f} s" if svc else ""), flush=True)
    return table(["labels", "JointSVM train", "OvR SVC(RBF) train", "speed-up"], rows)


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--record", action="store_true", help="write the results into docs/benchmarks.md")
    parser.add_argument("--quick", action="store_true", help="fewer seeds, no OvR-SVC in the label scaling")
    args = parser.parse_args()
    started = time.time()
    emo, emo_raw = emotions()
    print("MULAN emotions (train/test split)\n" + emo + "\n", flush=True)
    syn, syn_raw = synthetic(150)
    print("make_multilabel_classification, 150 labels, 4000/1000\n" + syn + "\n", flush=True)
    scaling = label_scaling((10, 50, 150, 300), with_svc=not args.quick)
    print("Training time against the number of labels\n" + scaling + "\n", flush=True)
    imputation, wins = kgha(2 if args.quick else 5)
    print("KGHA on planted latent-class tables (300 × 18)\n" + imputation + "\n", flush=True)
    speedup = syn_raw["OvR SVC(RBF)"]["train"] / syn_raw["JointSVM"]["train"]
    targets = [
        f"emotions: JointSVM micro-F1 {emo_raw['JointSVM']['micro']:.3f} "
        f"vs OvR SVC {emo_raw['OvR SVC(RBF)']['micro']:.3f}: "
        + ("met" if emo_raw["JointSVM"]["micro"] >= emo_raw["OvR SVC(RBF)"]["micro"] else "NOT met"),
        f"150 labels: training {speedup:.0f}× faster than OvR SVC (target ≥ 50×): "
        + ("met" if speedup >= 50 else "NOT met"),
        f"150 labels: micro-F1 {syn_raw['JointSVM']['micro']:.3f} vs OvR SVC {syn_raw['OvR SVC(RBF)']['micro']:.3f}: "
        + ("met" if syn_raw["JointSVM"]["micro"] >= syn_raw["OvR SVC(RBF)"]["micro"] else "NOT met"),
    ]
    for rate, acc_ok, rmse_ok, acc_gap, rmse_gap in wins:
        targets.append(
            f"KGHA best at {rate:.0%} missing: accuracy {'met' if acc_ok else 'NOT met'} ({acc_gap:+.3f} vs the best "
            f"baseline), RMSE {'met' if rmse_ok else 'NOT met'} ({rmse_gap:+.3f} lower than the best baseline)"
        )
    print("\n".join(targets))
    if args.record:
        record(
            "multilabel",
            f"## Joint SVM and KGHA (issue 4)\n\n{stamp('python -m benchmarks.multilabel --record')}\n"
            f"Run time {time.time() - started:.0f} s. Features standardised on the training split for every method; "
            f"OvR baselines are scikit-learn's defaults.\n\n### MULAN emotions\n\n{emo}\n\n"
            f"### 150 labels (`make_multilabel_classification(n_samples=5000, n_features=200, n_classes=150, "
            f"n_labels=3, random_state=0)`, 80/20)\n\n{syn}\n\n### Training time against the number of labels\n\n"
            f"{scaling}\n\n### KGHA: filling a planted latent-class table (300 objects, 12 categorical + 6 continuous, "
            f"5 seeds)\n\n{imputation}\n\n### Targets\n\n" + "\n".join(f"- {t}" for t in targets),
        )


if __name__ == "__main__":
    main()
