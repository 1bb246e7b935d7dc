"""Evaluation against the truth: metrics, scenario suites, reports."""
