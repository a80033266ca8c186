"""The learner (``vibr_learner.nodes.learner.main``) in a process of its own, with the given
arguments; at its end it prints, as the last line, a JSON object: the exit code and every
loaded module of dm_control, mujoco and vibr_sim. Usage: learner_modules.py TRAIN_ARGS..."""

import json
import sys

from vibr_learner.nodes.learner import main

code = main(sys.argv[1:])
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("dm_control", "mujoco", "vibr_sim"))
print(json.dumps({"code": code, "modules": loaded}), flush=True)
sys.exit(code)
