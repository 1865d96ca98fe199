"""Whom a one-sided source reported carries to the entities it left out, as far as the disagreeing columns show."""

from __future__ import annotations

import numpy as np

from roar.worker.evidence import Context, value_shares
from roar.worker.reports import Reports

VEG = np.array([1.0, 1.0, 0.0])  # [thing, vegetable, tool]
TOOL = np.array([1.0, 0.0, 1.0])


def kitchen(carry: bool, seed: int = 0):
    """12 vegetables, 12 tools; the web reports vegetables (only) in six columns nobody else observed, and in
    four columns a robot also tried the rest. With ``carry`` the robot finds what the reports say (vegetables
    true, tools false); without, its findings have nothing to do with the categories."""
    rng = np.random.default_rng(seed)
    veg, tools = [f"veg{i}" for i in range(12)], [f"tool{i}" for i in range(12)]
    features = {**{v: VEG for v in veg}, **{t: TOOL for t in tools}, "courgette": VEG, "cleaver": TOOL}
    rows = [(v, f"web{j}", True, "mined") for j in range(6) for v in veg if rng.random() < 0.4]
    for j in range(4):
        for o in veg + tools:
            if rng.random() < 0.5:
                truth = o.startswith("veg") if carry else bool(rng.random() < 0.5)
                rows.append((o, f"tried{j}", truth, "observed" if not truth else "mined"))
    X = np.array([(o, c) for o, c, _, _ in rows], dtype=object)
    y = np.array([v for _, _, v, _ in rows])
    return X, y, np.array([s for *_, s in rows], dtype=object), features


def test_reports_carry_to_a_category_mate_when_the_disagreeing_columns_show_they_do():
    X, y, sources, features = kitchen(carry=True)
    context = Context.of(X, y, (features, None), sources=sources)
    reports = context.reports()
    assert reports is not None and reports.values[True].beta > 0
    asked = np.array([("courgette", "web0"), ("cleaver", "web0")], dtype=object)
    mask, proba = context.one_sided(asked, np.array([False, True]))
    assert mask.all()
    share = value_shares(X, y)[True]
    courgette, cleaver = proba[:, 1]
    assert courgette > share > cleaver


def test_without_evidence_that_reports_carry_the_flat_share_stands():
    X, y, sources, features = kitchen(carry=False, seed=1)
    context = Context.of(X, y, (features, None), sources=sources)
    reports = context.reports()
    assert reports is None or reports.values[True].beta == 0.0
    mask, proba = context.one_sided(np.array([("courgette", "web0"), ("cleaver", "web0")], dtype=object),
                                    np.array([False, True]))  # fmt: skip
    assert mask.all()
    np.testing.assert_allclose(proba[:, 1], value_shares(X, y)[True])


def test_a_table_without_categories_keeps_the_flat_share():
    X, y, sources, _ = kitchen(carry=True)
    context = Context.of(X, y, (None, None), sources=sources)
    assert context.reports() is None


def test_an_entity_the_fit_never_saw_is_answered_from_its_categories():
    X, y, _, features = kitchen(carry=True)
    claims = {f"web{j}": True for j in range(6)}
    reports = Reports.of(set(X[:, 0].tolist()), X, y, claims, value_shares(X, y), features)
    assert reports is not None
    late = np.array([("courgette", "web1")], dtype=object)  # not among the entities the reports were fitted on
    (p,) = reports.probability(late, [True], np.array([0.3]))
    assert 0.3 < p < 1.0
