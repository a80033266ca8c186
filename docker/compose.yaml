# Simulator, learner and policy as separate containers on one DDS domain.
# Host networking with LOCALHOST discovery keeps all DDS traffic on this machine while the
# three containers still see each other (they share the host's loopback).
#
#   docker compose -f docker/compose.yaml up sim learner      # train from the sim container
#   docker compose -f docker/compose.yaml up sim policy       # deploy the exported policy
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
      -p task:=cartpole_swingup -p "observers:=[C0, C2]" -p mode:=lockstep
  learner:
    <<: *vibr
    depends_on: [sim]
    command: >
      ros2 run vibr_learner train --attach sim0 --run-dir /opt/vibr/runs/compose
  policy:
    <<: *vibr
    depends_on: [sim]
    restart: on-failure
    command: >
      ros2 run vibr_learner policy --ros-args -r __ns:=/sim0
      -p policy:=/opt/vibr/runs/compose/policy.pt
