"""VIBR-SAC learner, policy deployment, MCAP episodes and curriculum evaluation."""

from vibr_learner.cpu_threads import prepare_openmp

prepare_openmp()  # before anything imports torch: OpenMP reads its spin once, when it loads
