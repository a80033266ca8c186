# Defaults of the vibr_sim `sim` node, written from vibr_sim.node.SimParameters by python -m
# vibr_params vibr_sim.node:SimParameters src/vibr_sim/config/sim.yaml (tests/test_parameters.py
# checks it). Override with --ros-args -p name:=value or --params-file; ros2 param describe, or
# docs/sim.md, describes each.
/**:
  ros__parameters:
    task: cartpole_swingup  # a DCS task (cartpole_swingup, walker_walk, cheetah_run, finger_spin, reacher_easy, ball_in_cup_catch), any dm_control suite task as domain_task, or a plug-in entry point package.module:factory or path/file.py:factory (docs/own_robot.md)
    observers: [C0, C2]  # one curriculum domain per view (C0..C4), or full observer names like C2-eval-cam1-seed7
    split: train  # background video split of observers that do not name one: train or eval
    cameras: ['0']  # MuJoCo camera per observer, by name or index; a single value applies to all observers
    seed: 0  # world seed; episode e without a reset seed is seeded from (seed, e)
    image_size: 84  # width and height of every image, pixels, until a reset asks for another size (a learner asks for its own)
    quality: fast  # render quality: fast (no shadows, reflections, MSAA; ~1 ms/view) or standard (DMC look)
    mode: lockstep  # lockstep (wait for the action of each step) or realtime (fixed rate, hold the last action)
    rate_hz: -1.0  # realtime mode: steps per second; negative: the task's control rate (1 / (action repeat x control timestep), what a policy trained on it acts at); 0 runs as fast as the simulator can
    background_dir: ''  # DAVIS-style folder <dir>/<video>/<frame>.jpg; empty uses the built-in offline set
    wait_warning_period_s: 10.0  # lockstep: log a warning every this many seconds while waiting for an action
    republish_period_s: 1.0  # lockstep: publish the step that waits for its action again (same stamp) every this many seconds while it waits, so that a subscriber that joined late gets it; 0: only when a new subscriber matches
    frame_id_prefix: camera_  # header.frame_id of camera k is <prefix><k>
