"""Evaluation: trained policies scored on the curriculum's domains, and why they generalize.

Enters: run directories and their exported policies (``training``), the agent's checkpoints.
``cli`` (executable ``evaluate``) rolls the policies out on each domain's observers; ``scores``
turns returns into normalized scores, IQM with bootstrap intervals, generalization gaps and
plots; ``view_disagreement`` measures how far the agent's views disagree. Leaves: CSV, JSON and
plots. Last room of the flow: nothing imports it but ``experiments/``. Imports ``training``,
``agent``, ``observations``.
"""
