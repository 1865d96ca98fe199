"""Pure numpy/scipy learners of ROAR (no database code): scikit-learn estimators."""

from roar.learners.joint_svm import JointSVM
from roar.learners.kgha import KGHA
from roar.learners.knowledge_propagation import KnowledgePropagation
from roar.learners.mmr import DualSolution, HadamardKernel, solve_dual

__all__ = ["KGHA", "DualSolution", "HadamardKernel", "JointSVM", "KnowledgePropagation", "solve_dual"]
