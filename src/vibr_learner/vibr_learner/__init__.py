"""VIBR-SAC learner, policy deployment, MCAP episodes and curriculum evaluation."""
