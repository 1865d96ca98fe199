"""Pure numpy/scipy learners of ROAR (no database code): scikit-learn estimators."""

from roar.learners.knowledge_propagation import KnowledgePropagation
from roar.learners.mmr import DualSolution, HadamardKernel, solve_dual

__all__ = ["DualSolution", "HadamardKernel", "KnowledgePropagation", "solve_dual"]
