"""Precomputation (paper 4, docs/method.md): coarse C and D and level selection conditions, cached on disk."""
from precompute.homogenize import PrecomputeResult, TetCurves, precompute_levels, relax_subproblem
from precompute.plot import plot_curves

__all__ = ["PrecomputeResult", "TetCurves", "precompute_levels", "relax_subproblem", "plot_curves"]
