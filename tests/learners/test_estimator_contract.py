"""Every public estimator of roar.learners as scikit-learn expects: typed parameters, constraints, running examples."""

from __future__ import annotations

import ast
import doctest
import inspect
import re

import pytest
from sklearn.utils.estimator_checks import check_param_validation

from roar.learners import baselines, factorization, joint_svm, kgha, knowledge_propagation, taxonomy
from roar.learners.baselines import MarginalFrequency, PairFeatureSVC
from roar.learners.factorization import RelationalFactorization
from roar.learners.joint_svm import JointSVM
from roar.learners.kgha import KGHA
from roar.learners.knowledge_propagation import KnowledgePropagation
from roar.learners.taxonomy import TaxonomyBackoff

ESTIMATORS = [JointSVM, KGHA, KnowledgePropagation, RelationalFactorization, PairFeatureSVC, MarginalFrequency,
              TaxonomyBackoff]
MODULES = [joint_svm, kgha, knowledge_propagation, factorization, baselines, taxonomy]


def sections(doc: str) -> dict[str, str]:
    """numpydoc sections of a docstring: title → body."""
    parts = re.split(r"^(\w[\w ]*)\n-{3,}\n", inspect.cleandoc(doc), flags=re.M)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts) - 1, 2)}


@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: e.__name__)
def test_every_parameter_is_documented_with_its_type_and_default(estimator):
    doc = sections(estimator.__doc__)
    assert {"Parameters", "Attributes", "Examples"} <= set(doc), f"{estimator.__name__} lacks numpydoc sections"
    documented = dict(re.findall(r"^(\w+) : (.+)$", doc["Parameters"], re.M))
    for name, parameter in inspect.signature(estimator.__init__).parameters.items():
        if name == "self":
            continue
        assert name in documented, f"{estimator.__name__}: parameter {name} is not documented"
        default = re.search(r"default=(.+)$", documented[name])
        assert default, f"{estimator.__name__}: {name} has no 'default=' in '{documented[name]}'"
        assert ast.literal_eval(default.group(1)) == parameter.default, f"{estimator.__name__}: {name}'s default"
    assert re.search(r"^\w+_ : ", doc["Attributes"], re.M), f"{estimator.__name__} documents no fitted attribute"


@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: e.__name__)
def test_every_parameter_has_a_constraint(estimator):
    names = {n for n in inspect.signature(estimator.__init__).parameters if n != "self"}
    assert set(estimator._parameter_constraints) == names
    assert not hasattr(estimator, "_check_params"), "validation by hand instead of _parameter_constraints"


@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: e.__name__)
def test_invalid_parameters_are_refused_by_scikit_learns_validation(estimator):
    check_param_validation(estimator.__name__, estimator())


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_docstring_examples_run(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
