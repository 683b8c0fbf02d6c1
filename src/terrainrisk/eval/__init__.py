"""Layer 5, eval: ROC, test sets, evaluation and the report (imports any lower layer)."""
