# One service per node. DDS discovery stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), so the
# services share the host's network and IPC namespaces (FastDDS uses shared memory between processes).
# Start the simulator last-but-not-least: it starts paused only under the launcher, so here it runs at once and
# re-sends its waiting state whenever a node joins.
x-node: &node
  image: implant
  build:
    context: ..
    dockerfile: docker/Dockerfile
  network_mode: host
  ipc: host
  environment: &ros
    ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    ROS_DOMAIN_ID: "42"

services:
  sim:
    <<: *node
    command: ["sim", "--ros-args", "-p", "environment:=Hopper", "-p", "mode:=lockstep",
              "-p", "expect_state_perturbation:=true"]
  perturbation:
    <<: *node
    command: ["perturbation", "--ros-args", "-p", "environment:=Hopper", "-p", "kind:=motor", "-p", "sigma:=0.1"]
  planner:
    <<: *node
    command: ["planner", "--ros-args", "-p", "bundle:=models/hopper/gail", "-p", "method:=implant"]
  recorder:
    <<: *node
    command: ["recorder", "--ros-args", "-p", "output:=/home/implant/runs/compose/run.mcap"]
    volumes:
      - ./runs:/home/implant/runs
