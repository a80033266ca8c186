# Defaults of the learner node (ros2 run vibr_learner train), one per parameter of
# vibr_learner.training.config.TrainConfig, written by python -m vibr_params
# vibr_learner.training.config:TrainConfig src/vibr_learner/config/train.yaml (tests/test_parameters.py checks it).
# Use it as a template: --config FILE.yaml, or --ros-args --params-file FILE.yaml.
# Budget parameters (steps .. time_limit_s) left unset take the preset's value, and empty
# lists stay commented out (a ROS params file cannot give an empty array a type). The cpu and
# smoke presets also set image_size, agent.num_filters, agent.lr, agent.tau, n_step unless given: a copy of
# this whole file gives them (the paper's values), so delete those lines to keep the preset's.
# Presets: cpu: steps=12500, initial_steps=1000, updates_per_step=1.0, batch_size=64, replay_capacity=100000, eval_every=2500, eval_episodes=5, checkpoint_every=1250, time_limit_s=0.0, image_size=64, agent.num_filters=16, agent.lr=0.001, agent.tau=0.01, n_step=3; smoke: steps=1000, initial_steps=500, updates_per_step=0.25, batch_size=32, replay_capacity=10000, eval_every=0, eval_episodes=1, checkpoint_every=500, time_limit_s=300.0, image_size=64, agent.num_filters=16, agent.lr=0.001, agent.tau=0.01, n_step=3; paper: steps=525000, initial_steps=25000, updates_per_step=1.0, batch_size=128, replay_capacity=100000, eval_every=50000, eval_episodes=10, checkpoint_every=10000, time_limit_s=0.0.
# The cpu preset's steps, eval_every, checkpoint_every and time_limit_s follow a DCS task:
# cartpole_swingup: steps=12500, eval_every=2500, checkpoint_every=1250, time_limit_s=0.0; walker_walk: steps=50000, eval_every=10000, checkpoint_every=5000, time_limit_s=0.0; cheetah_run: steps=25000, eval_every=5000, checkpoint_every=2500, time_limit_s=0.0; finger_spin: steps=50000, eval_every=10000, checkpoint_every=5000, time_limit_s=2400.0; reacher_easy: steps=25000, eval_every=5000, checkpoint_every=2500, time_limit_s=0.0; ball_in_cup_catch: steps=25000, eval_every=5000, checkpoint_every=2500, time_limit_s=0.0
/**:
  ros__parameters:
    preset: auto  # budget and scale: cpu (the CPU scale: 64 px, 16 filters, 100k frames of a DCS task, at most 40 minutes of training for finger_spin; docs/results.md), smoke (that scale, minutes, learns nothing), paper (appendix F), auto (paper on CUDA, cpu otherwise) (auto | cpu | smoke | paper)
    task: finger_spin  # task: a DCS task, any dm_control suite task (domain_task), or a plug-in entry point package.module:factory or path/file.py:factory (docs/own_robot.md)
    observers: [C0, C2]  # curriculum domain of each training observer (K = their number)
    cameras: ['0']  # MuJoCo camera of each training observer, by name or index (one value applies to all): the own simulators' cameras; attached simulators have their own
    split: train  # curriculum split of the training observers (train | eval)
    agent:
      algo: vibr  # critic objective (vibr: the paper's method; erm: vibr at beta 0; drq: each view's own Bellman residual, no cross-view term; fm, curl, spr, dbc: drq plus the representation loss of feature matching, CURL, SPR, DBC between views of different observers) (vibr | erm | minmax | drq | fm | curl | spr | dbc)
      beta: -1.0  # VIBR variance weight; negative: the task's value from the paper (walker 5, ball_in_cup 0.1, others 1)
      fm_weight: 1.0  # weight of the feature-matching loss (algo fm)
      gamma: 0.99  # discount of the critic's return
      lr: 0.0003  # Adam learning rate of the actor, the critic (with its encoder) and the temperature (paper, appendix F: 3e-4; DrQ and RAD use 1e-3 for 100k-frame budgets)
      tau: 0.005  # EMA rate of the target critic (and of the target encoder); the paper's 5e-3, DrQ and DrQ-v2 use 0.01
      target_encoder: false  # target critic on an EMA copy of the conv stack (DrQ); false: on the online conv stack (the paper, DrQ-v2)
      init_temperature: 0.1  # initial SAC temperature alpha
      hidden_dim: 512  # units of each of the two hidden layers of the actor and critic heads (paper: 512; DrQ uses 1024)
      feature_dim: 50  # width of the trunk's output (LayerNorm, tanh) the heads read
      num_filters: 32  # channels of each conv layer of the encoder
      log_std_min: -10.0  # lower bound of the actor's log standard deviation
      log_std_max: 2.0  # upper bound of the actor's log standard deviation
      aug_pad: 4  # random shift of up to this many pixels, per view
      aug_copies: 1  # shifted copies of each view (DrQ's K = M): each view's target is the mean over its copies' targets and the critic loss the mean over its copies (DrQ: 2; 1: DrQ-v2)
      critic_grad_clip: 0.0  # max global norm of the critic's and encoder's gradient per update; 0: no clipping (the paper)
      precision: fp32  # agent's forward passes: fp32, or bf16 autocast for the convs and trunk linears (heads and Q values stay fp32; faster on CPUs with AMX/AVX512-BF16, where train's cpu and smoke presets take it unless it is given) (fp32 | bf16)
      channels_last: true  # channels-last memory format of the conv stack (faster on CPU and GPU)
    n_step: 1  # steps of the critic's bootstrapped return (paper: 1; DrQ-v2 uses 3)
    threads: 0  # torch CPU threads (0: torch's default); 1 often wins on a loaded or 2-core machine
    # steps:  # agent steps in total (random ones included)
    # initial_steps:  # agent steps with uniform random actions before learning
    # updates_per_step:  # gradient updates per agent step after the initial collection
    # batch_size:  # transitions per update
    # replay_capacity:  # transitions the replay holds
    # eval_every:  # agent steps between evaluations (0: only at the end)
    # eval_episodes:  # deterministic episodes per evaluation domain
    # checkpoint_every:  # agent steps between checkpoints (also on SIGINT/SIGTERM and at the end)
    # time_limit_s:  # seconds of training loop after which training ends as if its steps were done (final evaluation, checkpoint, export); 0: no limit
    eval_domains: [C0, C2]  # domains evaluated along training (eval split, single view 0)
    final_eval_domains: [C0, C1, C2, C3, C4]  # domains evaluated when training ends (the curriculum; empty: eval_domains)
    frame_stack: 3  # frames stacked per observation
    image_size: 84  # side of the square images the policy sees
    seed: 0  # seed of the agent, the replay sampling and the simulator's episodes
    device: auto  # torch device: auto (cuda if available), cpu, cuda, cuda:1, ...
    run_dir: ''  # run directory; empty: runs/<task>-<algo>-seed<seed>-<time>
    resume: ''  # run directory to continue from its last checkpoint (its config is used)
    # attach:  # namespaces of running simulator nodes to train from ("/" for none); empty: start an own simulator node
    sims: 1  # own simulator nodes to start when not attaching; each runs its own episodes and all are stepped at once (one batched forward pass for their actions)
    sim_mode: lockstep  # simulator mode of the own simulator nodes (lockstep)
    quality: fast  # render quality of the own simulator nodes (fast | standard)
    step_timeout_s: 5.0  # seconds to wait for the next synced step before giving the episode up
    max_failures: 5  # consecutive failed episodes (timeouts) on one simulator, each lost and taken back, before it is given up for good; a simulator is lost at its first failure and training goes on with the others
    sim_patience_s: 300.0  # seconds the run waits, with no simulator left, for one to come back; then it ends as a stop does (checkpoint, export, summary) and --resume continues it
    sim_restarts: 3  # restarts of an own simulator (--sims) whose process exited; one that exits again is given up with its exit code and the end of its log
    # dataset:  # MCAP episode files that fill the replay before training
    salvage: false  # read a truncated or corrupt dataset file up to where it breaks (its complete messages) instead of stopping with an error
    progress: true  # show a progress bar
