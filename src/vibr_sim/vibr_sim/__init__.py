"""Multi-camera dm_control simulator with per-view distraction observers."""
