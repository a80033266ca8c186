# Defaults of the vibr_sim `sim` node (the node reads them from here; override with
# --ros-args -p name:=value or --params-file). Descriptions: ros2 param describe, or
# docs/sim.md.
/**:
  ros__parameters:
    task: cartpole_swingup          # one of the six DCS tasks
    observers: [C0, C2]             # one curriculum domain per view; or names like C2-eval-cam1-seed7
    split: train                    # video split of observers that do not name one: train | eval
    cameras: [0]                    # MuJoCo camera per observer (one value: all observers)
    seed: 0                         # world seed: episode e is seeded from (seed, e)
    image_size: 84                  # square images, pixels
    quality: fast                   # fast | standard
    mode: lockstep                  # lockstep | realtime
    rate_hz: -1.0                   # realtime step rate; -1 = the task's control rate (cartpole 12.5); 0 = as fast as it goes
    background_dir: ""              # DAVIS-style <dir>/<video>/<frame>.jpg; empty = built-in set
    wait_warning_period_s: 10.0     # lockstep: warn every this many seconds while no action comes
    republish_period_s: 1.0         # lockstep: the waiting step goes out again this often (0: on new subscribers only)
    frame_id_prefix: camera_        # header.frame_id of view k is <prefix><k>
