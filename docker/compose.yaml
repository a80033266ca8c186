# Simulator, learner and policy as separate containers on one DDS domain.
# Host networking with LOCALHOST discovery keeps all DDS traffic on this machine while the
# three containers still see each other (they share the host's loopback).
#
#   docker compose -f docker/compose.yaml up sim learner      # train from the sim container
#   docker compose -f docker/compose.yaml up sim policy       # deploy the exported policy
#
# The services start in any order: the learner waits up to 120 s for the simulator, and a
# lockstep simulator publishes the step that waits for its action again when a subscriber joins
# (and every second while it waits), so a learner or policy node that comes up later gets it.
# The sim renders at its default 84 px until the learner's reset asks for the learner's size (64 px
# under the cpu preset that `auto` picks without a GPU), so it gives what train's own simulator does.
# For simulators on other hosts see docs/training.md ("Simulators on other machines").
x-vibr: &vibr
  image: vibr-ros
  build:
    context: ..
    dockerfile: docker/Dockerfile
  network_mode: host
  ipc: host
  environment:
    ROS_DOMAIN_ID: "42"
    ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    MUJOCO_GL: egl
  volumes:
    - ../runs:/opt/vibr/runs

services:
  sim:
    <<: *vibr
    command: >
      ros2 run vibr_sim sim --ros-args -r __ns:=/sim0
      -p task:=finger_spin -p "observers:=[C0, C2]" -p mode:=lockstep
  learner:
    <<: *vibr
    restart: on-failure  # e.g. no simulator within 120 s
    command: >
      ros2 run vibr_learner train --attach sim0 --run-dir /opt/vibr/runs/compose
  policy:
    <<: *vibr
    restart: on-failure  # until the learner has exported runs/compose/policy.pt
    command: >
      ros2 run vibr_learner policy --ros-args -r __ns:=/sim0
      -p policy:=/opt/vibr/runs/compose/policy.pt
