"""Evaluation: the paper's metrics, the simulated-tracking-failure navigation
experiment, tables beside the paper's numbers and figures."""
