"""Evaluation: the run, the paper's metric, per-cell confidence, the report, renders and their options."""
