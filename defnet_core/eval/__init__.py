"""`defnet eval`: DeFNet, its ablations and the baselines on the simulated goals; the paper's tables.

runner.py runs the episodes (resumable, worker processes), tables.py turns episode records into the
tables (a pure function), figures.py draws them.
"""

from defnet_core.eval.runner import EvalConfig, EvalError, EvalSummary, run_eval

__all__ = ["EvalConfig", "EvalError", "EvalSummary", "run_eval"]
