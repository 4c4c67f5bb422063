"""Design of experiments and response-surface methodology (Box–Behnken designs,
full quadratic OLS with Design-Expert-style ANOVA, Derringer desirability).

Modules: :mod:`design.doe`, :mod:`design.rsm`, :mod:`design.desirability`,
:mod:`design.plots`, :mod:`design.optimise` (projected gradient design optimisation, SPSA
baseline), :mod:`design.gradcheck` (AD against finite differences), :mod:`design.replicates` (how much
of an outcome's spread is the designs' and how much the replicates').  CLIs:
``python -m design.rsm --help``, ``python -m design.optimise --help``,
``python -m design.gradcheck --help``.  Names are
imported lazily so that ``python -m design.rsm`` runs cleanly.
"""
import importlib

_EXPORTS = {
    "box_behnken": "doe", "coded_to_natural": "doe", "natural_to_coded": "doe", "parse_ranges": "doe",
    "Goal": "desirability", "optimize": "desirability",
    "overall": "desirability", "RSMModel": "rsm", "fit_rsm": "rsm", "get_transform": "rsm",
    "quadratic_terms": "rsm", "reduce_model": "rsm", "load_design_csv": "rsm",
    "Box": "optimise", "coded_box": "optimise", "project": "optimise", "projected_gradient": "optimise",
    "DesignObjective": "optimise", "responses_objective": "optimise", "desirability_scalarisation": "optimise",
    "weighted_sum_scalarisation": "optimise", "synthetic_objective": "optimise", "OptimiserConfig": "optimise",
    "minimise": "optimise", "SPSAConfig": "optimise", "spsa": "optimise", "equal_budget": "optimise",
    "GradCheck": "gradcheck", "relative_error": "gradcheck", "reliability": "replicates",
}
__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'design' has no attribute {name!r}")
