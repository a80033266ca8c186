"""Experiments of the paper reproduced on this stack; run each with ``python -m experiments.NAME``."""
