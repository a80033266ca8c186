"""The ``train`` executable over real DDS with real ``sim`` nodes (separate processes): resume after
``kill -9``, two simulators feeding one learner, and a camera that stops publishing."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.waiting import wait_for

REPO = Path(__file__).resolve().parents[1]
PEERS = REPO / "tests" / "ros_peers"
IMAGE = 48
# Tiny budgets: small frames and batches, few updates, one C0 evaluation episode at the end.
COMMON = ["--image-size", str(IMAGE), "--batch-size", "16", "--updates-per-step", "0.1",
          "--final-eval-domains", "--eval-domains", "C0",
          "--eval-episodes", "1", "--eval-every", "0", "--no-progress", "--device", "cpu", "--preset", "cpu"]


def start_train(processes, ros_env, log: Path, args: list[str]):
    """train with the tiny budget; its own simulators run cartpole_swingup (125-step episodes),
    an attached learner takes the simulators' task."""
    task = [] if "--task" in args or "--attach" in args else ["--task", "cartpole_swingup"]
    return processes.executable("vibr_learner", "train", [*COMMON, *task, *args], env=ros_env,
                                stdout=open(log, "w"), stderr=subprocess.STDOUT)


def start_sim(processes, ros_env, args: list[str]):
    return processes.executable("vibr_sim", "sim", ["--ros-args", "-p", f"image_size:={IMAGE}", *args],
                                env=ros_env, stdout=open(os.devnull, "w"), stderr=subprocess.STDOUT)


def wait_exit(proc, log: Path, timeout: float) -> str:
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"train did not end within {timeout} s:\n{log.read_text()[-3000:]}")
    return log.read_text()


def checkpoint_steps(run: Path) -> list[int]:
    return sorted(int(p.stem.split("_")[1]) for p in (run / "checkpoints").glob("step_*.pt"))


def train_steps(run: Path) -> list[int]:
    lines = (run / "train.csv").read_text().splitlines()[1:]
    return [int(line.split(",")[0]) for line in lines]


def csv_rows(path: Path, drop: tuple[str, ...] = ("wall_s",)) -> list[dict[str, str]]:
    """A run's CSV log as rows, without the columns that time the run."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    return [{k: v for k, v in zip(header, line.split(",")) if k not in drop} for line in lines[1:]]


def test_a_run_killed_with_kill_9_resumes_to_the_state_of_an_uninterrupted_run(processes, ros_env, tmp_path):
    """``kill -9`` of ``train`` after its checkpoint at step 125, resumed to step 140, ends in the state
    of an uninterrupted run of the same seed at step 140, bit for bit: agent parameters, Adam
    moments, temperature, update counter and the agent's generator; the loop's counters and
    generator; the replay's transitions and its sampling generator; the losses logged and the
    evaluation return at step 140.

    The checkpoint lands at an episode's end (cartpole_swingup: 125 steps), because a resumed run
    starts a new episode from the reset seed (the simulator's physics and distraction state are
    not in the checkpoint): mid-episode, the uninterrupted run would go on with its episode and
    the two could not be compared exactly. Both runs take learning steps before and after it.
    Over ROS the runs are exact because the simulator is in lockstep: each step is computed from
    the action that answers it, whenever it arrives (a lost image is sent again), so no timing
    decides what is trained on; a step timeout would (it gives the episode up), hence its
    generous value. The killed run is given far more steps than it is let to take, so the kill
    cannot race with its end; steps is the one setting a resume may change."""
    from tests.test_training_checkpoint import assert_same_state, saved_replay
    from vibr_learner.training.checkpoint import load_checkpoint

    budget = ["--initial-steps", "100", "--checkpoint-every", "125", "--eval-every", "1000", "--time-limit-s", "0",
              "--step-timeout-s", "60"]
    reference, run = tmp_path / "reference", tmp_path / "run"
    ref_log, log = tmp_path / "reference.log", tmp_path / "first.log"
    ref_proc = start_train(processes, ros_env, ref_log, ["--steps", "140", "--run-dir", str(reference), *budget])
    proc = start_train(processes, ros_env, log, ["--steps", "100000", "--run-dir", str(run), *budget])
    wait_for(lambda: run.exists() and 125 in checkpoint_steps(run), 240, "the checkpoint of step 125", proc, log)
    sim_pid = int(log.read_text().split("started own simulator (pid ")[1].split(",")[0])
    os.kill(proc.pid, signal.SIGKILL)  # the learner only; its simulator must follow by itself
    proc.wait(timeout=5)
    assert checkpoint_steps(run) == [125] and not (run / "summary.json").exists()
    wait_for(lambda: not _alive(sim_pid), 30, "the own simulator to end after its learner")

    log2 = tmp_path / "resume.log"
    proc2 = start_train(processes, ros_env, log2, ["--resume", str(run), "--steps", "140"])
    out = wait_exit(proc2, log2, 240)
    assert proc2.returncode == 0, out
    assert "resumed from step 125 (2 updates" in out and "done: 140 steps" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["resumed_from"] == 125 and summary["steps"] == 140 and not summary["stopped"]
    # The last line: minutes and the final evaluation (no random return: no random episode ended
    # within the 100 random steps).
    last = out.strip().splitlines()[-1]
    assert summary["random_return"] is None and "random policy" not in last, last
    assert f"updates in {summary['wall_s'] / 60:.1f} min" in last and \
        f"final eval return C0 {summary['eval']['C0']:.1f}, " in last, last
    for name in ("policy.pt", "curve.png", "eval.csv", "updates.csv", "config.yaml"):
        assert (run / name).stat().st_size > 0
    assert not [p for p in (run / "checkpoints").iterdir() if p.name.startswith(".")]  # no temp file left
    # Exported with the period it was trained at (cartpole: action repeat 8 x 10 ms), which the policy node acts at.
    from vibr_learner.training.export import load_policy

    policy = load_policy(run / "policy.pt", "cpu")
    assert policy.control_period_s == pytest.approx(0.08)
    assert policy.actuator_names == ["slide"]  # the simulator's model names its one actuator

    ref_out = wait_exit(ref_proc, ref_log, 240)
    assert ref_proc.returncode == 0, ref_out
    theirs, mine = (load_checkpoint(r / "checkpoints" / "step_000000140.pt") for r in (reference, run))
    assert mine["agent"]["update_count"] == 4 and mine["loop"]["failed_episodes"] == 0
    for key in ("agent", "agent_config", "loop", "rng", "last_eval"):  # "config" holds the run's own paths
        assert_same_state(mine[key], theirs[key], key)
    assert_same_state(saved_replay(run / "checkpoints" / mine["replay"]),
                      saved_replay(reference / "checkpoints" / theirs["replay"]), "replay")
    for name in ("train.csv", "updates.csv", "eval.csv"):
        assert csv_rows(run / name) == csv_rows(reference / name), name
    assert [row["step"] for row in csv_rows(run / "eval.csv")] == ["140"]  # the evaluation after the resume


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has exited
        return f.read().split(")")[-1].split()[0] != "Z"


def test_two_simulators_under_namespaces_feed_one_learner(processes, ros_env, tmp_path):
    for k in range(2):
        start_sim(processes, ros_env, ["-r", f"__ns:=/sim{k}", "-p", f"seed:={k + 10}"])
    run = tmp_path / "run"
    log = tmp_path / "train.log"
    # Budget given as ROS parameters: they override the flags.
    proc = start_train(processes, ros_env, log, ["--attach", "sim0", "sim1", "--run-dir", str(run), "--steps", "9",
                                                 "--ros-args", "-p", "steps:=260", "-p", "initial_steps:=200"])
    out = wait_exit(proc, log, 240)
    assert proc.returncode == 0, out
    assert "from 2 simulator(s) [/sim0/, /sim1/]" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 260 and summary["updates"] == 6
    rows = [line.split(",") for line in (run / "train.csv").read_text().splitlines()[1:]]
    assert {row[3] for row in rows} == {"0", "1"}  # episodes from each simulator, into one replay
    steps = [e["steps"] for e in summary["environments"]]
    assert sum(steps) == 260 and min(steps) > 0, steps
    # Both stepped at once, not in turn: in turn, the first 125-step episode would end at overall
    # step 125; at once, each first episode ends only after the other simulator's steps too (how
    # many depends on how fast each simulator gets CPU on a loaded machine).
    first_end = {env: min(int(row[0]) for row in rows if row[3] == env) for env in ("0", "1")}
    assert min(first_end.values()) > 150, first_end
    assert [d["namespace"] for d in summary["drops"]] == ["/sim0/", "/sim1/"]
    assert all(d["completed"] > 0 and d["dropped"] == 0 for d in summary["drops"])


def test_one_of_two_attached_simulators_killed_mid_run_is_reported_and_training_goes_on(processes, ros_env,
                                                                                         tmp_path):
    sims = [start_sim(processes, ros_env, ["-r", f"__ns:=/sim{k}", "-p", f"seed:={k + 20}"]) for k in range(2)]
    run = tmp_path / "run"
    log = tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--attach", "sim0", "sim1", "--run-dir", str(run), "--steps", "700",
                                                 "--initial-steps", "700", "--step-timeout-s", "1",
                                                 "--max-failures", "2"])
    wait_for(lambda: (run / "train.csv").exists() and len(train_steps(run)) >= 2, 150, "an episode from each simulator",
               proc, log)
    os.killpg(sims[1].pid, signal.SIGKILL)
    out = wait_exit(proc, log, 150)
    assert proc.returncode == 0, out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 700 and not summary["stopped"]
    envs = {e["name"]: e for e in summary["environments"]}
    lost = envs["/sim1/"]["lost_at_step"]
    assert lost is not None and envs["/sim0/"]["lost_at_step"] is None
    assert "/sim1/ lost at step" in out and "training goes on with /sim0/" in out, out
    assert f"simulators lost: /sim1/ at step {lost}" in out
    assert envs["/sim0/"]["steps"] + envs["/sim1/"]["steps"] == 700 and envs["/sim0/"]["steps"] >= 700 - lost
    rows = [line.split(",") for line in (run / "train.csv").read_text().splitlines()[1:]]
    assert {row[3] for row in rows if int(row[0]) > lost + 130} == {"0"}  # only sim0's episodes after the loss


def test_the_attached_learner_learns_the_task_from_the_simulator_and_never_imports_it(processes, ros_env, tmp_path):
    start_sim(processes, ros_env, ["-r", "__ns:=/reacher", "-p", "task:=reacher_easy", "-p", "observers:=[C0, C1]"])
    run = tmp_path / "run"
    proc = processes.python([str(PEERS / "learner_modules.py"), *COMMON, "--attach", "reacher", "--run-dir", str(run),
                             "--steps", "30", "--initial-steps", "20", "--agent.hidden-dim", "32", "--eval-domains"],
                            env=ros_env)  # no evaluation: the last flag leaves eval_domains empty
    out, _ = proc.communicate(timeout=240)
    result = json.loads(out.strip().splitlines()[-1])
    assert result["code"] == 0, out
    assert result["modules"] == [], result["modules"]  # no dm_control, mujoco or vibr_sim in the learner
    summary = json.loads((run / "summary.json").read_text())
    assert summary["task"] == "reacher_easy" and summary["steps"] == 30 and summary["updates"] == 1
    from vibr_learner.training.export import load_policy

    meta = load_policy(run / "policy.pt", device="cpu").metadata
    assert (meta["task"], meta["action_dim"], meta["action_low"], meta["action_high"]) == (
        "reacher_easy", 2, [-1.0, -1.0], [1.0, 1.0])
    assert meta["control_period_s"] == pytest.approx(4 * 0.02)  # action repeat 4 x reacher's 20 ms
    assert meta["actuator_names"] == ["shoulder", "wrist"]  # from the attached simulator's reset response


def test_the_environment_learns_the_actuators_names_from_the_reset_response(ros_env):
    """What a simulator says of its actuators (vibr_msgs/srv/ResetEpisode actuator_names) is what
    the trainer exports; a count that does not match the action is refused, naming both."""
    import rclpy
    from vibr_msgs.srv import ResetEpisode

    from vibr_learner.training.ros_environment import RosEnvironment

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("environment_test", context=context)
        env = RosEnvironment(node, "sim0", num_views=1, image_size=IMAGE, timeout_s=1.0, timeout_error=TimeoutError)
        response = ResetEpisode.Response(success=True, observer_names=["C0"], task="walker_walk",
                                         action_low=[-1.0, -1.0], action_high=[1.0, 1.0], action_repeat=2,
                                         control_timestep=0.025, actuator_names=["right_hip", "left_hip"])
        env._learn(response)
        assert env.actuator_names == ["right_hip", "left_hip"] and env.action_dim == 2
        env._learn(ResetEpisode.Response(**{**{f: getattr(response, f) for f in response.get_fields_and_field_types()},
                                            "actuator_names": []}))
        assert env.actuator_names == []  # a simulator that does not name them
        response.actuator_names = ["right_hip"]
        with pytest.raises(ValueError, match=r"names 1 actuators \(right_hip\) for an action of 2 entries"):
            env._learn(response)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_a_camera_that_stops_publishing_is_counted_and_warned_about_never_a_hang(processes, ros_env, tmp_path):
    start_sim(processes, ros_env, ["-r", "camera_1/image_raw:=camera_1/unrelayed"])
    relay = processes.python([str(PEERS / "camera_relay.py"), "/camera_1/unrelayed", "/camera_1/image_raw",
                              "150", "2.5"], env=ros_env)
    assert relay.stdout.readline().strip() == "ready"
    run = tmp_path / "run"
    log = tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--attach", "/", "--run-dir", str(run), "--steps", "300",
                                                 "--initial-steps", "300", "--step-timeout-s", "1",
                                                 "--max-failures", "5"])
    out = wait_exit(proc, log, 180)  # a hang fails here; each wait for a step ends after its 1 s timeout
    assert proc.returncode == 0, out
    assert relay.stdout.readline().strip() == "paused"
    assert relay.stdout.readline().strip() == "resumed"
    assert "WARN" in out and "given up" in out and "missing camera_1" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 300 and summary["failed_episodes"] >= 1
    drops = summary["drops"][0]
    assert drops["dropped"] >= 1 and drops["missing"].get("camera_1", 0) >= 1
    assert set(drops["missing"]) == {"camera_1"}


def test_a_lost_image_is_published_again_and_costs_no_episode(processes, ros_env, tmp_path):
    start_sim(processes, ros_env, ["-r", "camera_1/image_raw:=camera_1/unrelayed"])
    relay = processes.python([str(PEERS / "camera_relay.py"), "/camera_1/unrelayed", "/camera_1/image_raw",
                              "150", "0"], env=ros_env)  # drops one image, mid-episode 2
    assert relay.stdout.readline().strip() == "ready"
    run = tmp_path / "run"
    log = tmp_path / "train.log"
    # A generous step timeout: on a loaded machine a slow step must not pass for a lost one.
    proc = start_train(processes, ros_env, log, ["--attach", "/", "--run-dir", str(run), "--steps", "300",
                                                 "--initial-steps", "300", "--step-timeout-s", "30"])
    out = wait_exit(proc, log, 180)
    assert proc.returncode == 0, out
    assert relay.stdout.readline().strip() == "paused"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 300 and summary["failed_episodes"] == 0, out
    drops = summary["drops"][0]
    assert drops["resent_actions"] >= 1 and drops["dropped"] == 0, drops
    assert drops["duplicates"] >= 1  # the parts that had arrived came twice; the first copy is kept


def test_a_camera_that_never_comes_back_ends_training_after_its_patience_with_a_checkpoint(processes, ros_env,
                                                                                           tmp_path):
    start_sim(processes, ros_env, ["-r", "camera_1/image_raw:=camera_1/unrelayed"])
    relay = processes.python([str(PEERS / "camera_relay.py"), "/camera_1/unrelayed", "/camera_1/image_raw",
                              "60", "inf"], env=ros_env)
    assert relay.stdout.readline().strip() == "ready"
    run, log = tmp_path / "run", tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--attach", "/", "--run-dir", str(run),
                                                 "--steps", "300", "--initial-steps", "300",
                                                 "--step-timeout-s", "1", "--sim-patience-s", "2"])
    out = wait_exit(proc, log, 180)
    assert proc.returncode == 1, out
    assert "missing camera_1" in out and "no simulator came back within 2 s" in out, out
    assert f"continue it with: train --resume {run}" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["no_simulator_left"] and 0 < summary["steps"] < 60
    assert checkpoint_steps(run) == [summary["steps"]] and (run / "policy.pt").exists()


def own_sim_pid(log: Path) -> int:
    """The pid of the learner's (newest) own simulator, from its log."""
    pids = [int(m) for m in re.findall(r"own simulator (?:\(pid |/\S+ restarted \(pid )(\d+)", log.read_text())]
    return pids[-1]


def logged_at(log: Path, text: str) -> float:
    """The ROS time stamp (s) of the first log line that holds ``text``."""
    return next(float(m.group(1)) for m in re.finditer(r"\[(\d+\.\d+)\] \[learner\]: (.*)", log.read_text())
                if text in m.group(2))


def test_an_own_simulator_killed_is_seen_within_a_second_restarted_and_the_run_finishes(processes, ros_env,
                                                                                       tmp_path):
    run, log = tmp_path / "run", tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--run-dir", str(run), "--steps", "400", "--initial-steps", "400",
                                                 "--checkpoint-every", "200"])
    wait_for(lambda: (run / "train.csv").exists() and len(train_steps(run)) >= 1, 150, "an episode", proc, log)
    killed_at = time.time()
    os.kill(own_sim_pid(log), signal.SIGKILL)
    out = wait_exit(proc, log, 240)
    assert proc.returncode == 0, out
    assert logged_at(log, "lost at step") - killed_at < 1.0, out  # seen by its exit, not by a timeout
    assert "exited, exit code -9" in out and "restarting it (1/3)" in out and "taken back at step" in out
    summary = json.loads((run / "summary.json").read_text())
    [env] = summary["environments"]
    assert summary["steps"] == 400 and env["restarts"] == 1 and env["losses"][0]["regained_at_step"] is not None
    assert "1 own simulator restart(s)" in out
    from vibr_learner.training.replay import MultiViewReplay
    from vibr_learner.training.run_dir import RunDir

    assert checkpoint_steps(run) == [200, 400]
    assert len(MultiViewReplay.load(RunDir(run).replay_path(400))) == 400  # every step it collected


def test_an_own_simulator_that_keeps_dying_is_given_up_with_its_exit_code_and_log(processes, ros_env, tmp_path):
    run, log = tmp_path / "run", tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--run-dir", str(run), "--steps", "400", "--initial-steps", "400",
                                                 "--sim-restarts", "0"])
    wait_for(lambda: (run / "train.csv").exists() and len(train_steps(run)) >= 1, 150, "an episode", proc, log)
    os.kill(own_sim_pid(log), signal.SIGKILL)
    out = wait_exit(proc, log, 120)
    assert proc.returncode == 1, out
    assert "given up for good" in out and "after 0 restarts (sim_restarts 0): exit code -9" in out, out
    assert f"last lines of {run / 'sim.log'}" in out and "every simulator is given up for good" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["no_simulator_left"] and summary["environments"][0]["gone"]
    assert checkpoint_steps(run) == [summary["steps"]]


def test_ctrl_c_ends_training_cleanly_with_a_checkpoint(processes, ros_env, tmp_path):
    run = tmp_path / "run"
    log = tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--steps", "100000", "--initial-steps", "100000",
                                                 "--checkpoint-every", "0", "--run-dir", str(run)])
    wait_for(lambda: (run / "train.csv").exists() and len(train_steps(run)) >= 1, 150, "an episode to end", proc, log)
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C in a terminal: the learner and its simulator
    out = wait_exit(proc, log, 60)
    assert proc.returncode == 0, out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stopped"] and 125 <= summary["steps"] < 100000
    assert checkpoint_steps(run) == [summary["steps"]]
    assert (run / "policy.pt").stat().st_size > 0 and "stopped:" in out


def configured(argv: list[str]):
    import rclpy
    from rclpy.node import Node

    from vibr_learner.nodes.learner import configure, split_argv
    from vibr_learner.training.run_dir import RunDir

    explicit, full = split_argv(argv)
    context = rclpy.Context()
    rclpy.init(args=full, context=context)
    node = Node("learner", context=context)
    try:
        return configure(node, explicit, False, lambda d: RunDir(d).load_config())
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_ros_parameters_override_flags_and_the_params_file(ros_env):
    config = configured(["--steps", "7", "--batch-size", "9", "--ros-args", "--params-file",
                         str(REPO / "src/vibr_learner/config/train.yaml"), "-p", "batch_size:=5",
                         "-p", "updates_per_step:=1", "-p", "observers:=[C0, C3]"])
    assert (config.steps, config.batch_size, config.updates_per_step) == (7, 5, 1.0)
    assert config.observers == ["C0", "C3"] and config.preset == "cpu" and config.attach == []
    assert config.image_size == 84  # the whole params file gives the paper's scale over the cpu preset's
    assert configured([]).image_size == 64 and configured(["--ros-args", "-p", "image_size:=84"]).image_size == 84


def test_a_resumed_run_keeps_what_defines_it(ros_env, tmp_path):
    from vibr_learner.training.config import from_mapping
    from vibr_learner.training.run_dir import RunDir

    RunDir(tmp_path).save_config(from_mapping({"agent.algo": "drq"}).resolve(False))
    assert configured(["--resume", str(tmp_path), "--steps", "99"]).steps == 99
    assert configured(["--resume", str(tmp_path)]).agent.algo == "drq"
    with pytest.raises(ValueError, match="cannot change agent.algo"):
        configured(["--resume", str(tmp_path), "--agent.algo", "vibr"])
    with pytest.raises(ValueError, match="cannot change batch_size"):
        configured(["--resume", str(tmp_path), "--ros-args", "-p", "batch_size:=3"])


def test_train_attached_to_a_dm_control_suite_task_takes_it_by_its_domain_task_name(processes, ros_env, tmp_path):
    """A suite task beyond the six (cartpole_balance: the cartpole domain's action repeat 8)."""
    start_sim(processes, ros_env, ["-r", "__ns:=/balance", "-p", "task:=cartpole_balance", "-p", "observers:=[C0, C2]"])
    run = tmp_path / "run"
    log = tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--task", "cartpole_balance", "--attach", "balance", "--run-dir",
                                                 str(run), "--steps", "30", "--initial-steps", "20",
                                                 "--agent.hidden-dim", "32", "--eval-domains"])
    out = wait_exit(proc, log, 240)
    assert proc.returncode == 0, out[-3000:]
    from vibr_learner.training.export import load_policy

    meta = load_policy(run / "policy.pt", device="cpu").metadata
    assert (meta["task"], meta["observer"], meta["control_period_s"]) == ("cartpole_balance", "C0-train-cam0-seed1",
                                                                          pytest.approx(8 * 0.01))
    assert json.loads((run / "summary.json").read_text())["steps"] == 30


def test_train_runs_the_worked_example_by_its_entry_point_and_evaluate_reads_its_policy(processes, ros_env,
                                                                                         tmp_path):
    """``train --task examples.two_link_rig.task:make_task`` with its three named cameras, its own
    simulator started with them, the learner importing no simulator code; ``evaluate`` then runs
    the exported policy from the camera it was trained on, in C0 and C2."""
    run, report = tmp_path / "run", tmp_path / "eval"
    proc = processes.python([str(PEERS / "learner_modules.py"), *COMMON, "--task",
                             "examples.two_link_rig.task:make_task", "--observers", "C0", "C2", "C2", "--cameras",
                             "front", "side", "overhead", "--run-dir", str(run), "--steps", "30", "--initial-steps",
                             "20", "--agent.hidden-dim", "32", "--eval-domains"], env=ros_env, cwd=REPO)
    out, _ = proc.communicate(timeout=300)
    result = json.loads(out.strip().splitlines()[-1])
    assert result["code"] == 0 and result["modules"] == [], out[-3000:]
    sim_log = (run / "sim.log").read_text()
    assert "3 views (C0-train-camfront-seed1, C2-train-camside-seed2, C2-train-camoverhead-seed3; cameras " \
           "front, side, overhead)" in sim_log, sim_log[-2000:]
    from vibr_learner.training.export import load_policy

    meta = load_policy(run / "policy.pt", device="cpu").metadata
    assert (meta["task"], meta["observer"], meta["action_dim"]) == ("examples.two_link_rig.task:make_task",
                                                                    "C0-train-camfront-seed1", 2)
    assert meta["control_period_s"] == pytest.approx(4 * 0.02)
    evaluate = processes.executable("vibr_learner", "evaluate", [str(run), "--episodes", "1", "--domains", "C0", "C2",
                                                                 "--out", str(report), "--reps", "100"],
                                    env=ros_env, cwd=REPO)
    out, _ = evaluate.communicate(timeout=300)
    assert evaluate.returncode == 0, out[-3000:]
    [evaluated] = json.loads((report / "episodes.json").read_text())["runs"]
    assert (evaluated["task"], evaluated["camera"]) == ("examples.two_link_rig.task:make_task", "front")
    assert set(evaluated["returns"]) == {"C0", "C2"}
    assert all(0.0 <= r[0] <= 1000.0 for r in evaluated["returns"].values())


def test_a_bad_task_stops_train_with_the_simulators_own_error(processes, ros_env, tmp_path):
    log = tmp_path / "train.log"
    proc = start_train(processes, ros_env, log, ["--task", "examples.two_link_rig.task:make_robot", "--run-dir",
                                                 str(tmp_path / "run")])
    out = wait_exit(proc, log, 120)
    assert proc.returncode == 1
    assert "exited while starting; sim.log (exit code 2): vibr_sim sim: task " \
           "'examples.two_link_rig.task:make_robot': examples.two_link_rig.task has no 'make_robot' (it has" in out, out
