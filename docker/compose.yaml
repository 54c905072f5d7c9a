# The stack as one service per node plus a one-shot `run` service that is their lifecycle manager.
#
#   podman-compose -f docker/compose.yaml up --abort-on-container-exit --exit-code-from run
#   docker compose -f docker/compose.yaml up --abort-on-container-exit --exit-code-from run
#
# The node services start unconfigured (autostart:=false) and wait. `run` (implant-run --attach) sets their
# parameters from the run configuration, configures them in order, activates them (the simulator last), runs the
# episodes, brings them back down and writes the report; its exit code is the stack's (non-zero when a node
# fails), and --abort-on-container-exit stops the node services with it. Every run gets a folder of its own,
# runs/<timestamp>/ (recording, params, report), on the `runs` volume, or on the host folder IMPLANT_RUNS names
# (owned by uid 1000, the containers' user). Settings: IMPLANT_CONFIG (a file of implant_bringup/config or a path
# inside the image), IMPLANT_STEPS, and ROS_DOMAIN_ID here, in one place.
#
# The live view (Foxglove, ws://127.0.0.1:8765 on the host): the `live` profile adds the bridge node, and
# IMPLANT_FOXGLOVE=true tells `run` to bring it up with the others (IMPLANT_WAIT_FOR_VIEWER=true: the episodes
# start once Foxglove watches):
#   IMPLANT_FOXGLOVE=true podman-compose -f docker/compose.yaml --profile live up --abort-on-container-exit \
#     --exit-code-from run
#
# DDS discovery stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), so the services share the host's
# network and IPC namespaces (Fast DDS uses shared memory between processes).
x-node: &node
  image: localhost/implant:runtime
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: runtime
  network_mode: host
  ipc: host
  environment:
    ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
  volumes:
    - "${IMPLANT_RUNS:-runs}:/home/implant/runs"

services:
  sim:
    <<: *node
    command: ["sim", "--ros-args", "-p", "autostart:=false"]
  perturbation:
    <<: *node
    command: ["perturbation", "--ros-args", "-p", "autostart:=false"]
  planner:
    <<: *node
    command: ["planner", "--ros-args", "-p", "autostart:=false"]
  recorder:
    <<: *node
    command: ["recorder", "--ros-args", "-p", "autostart:=false"]
  bridge:
    <<: *node
    profiles: [live]
    command: ["bridge", "--ros-args", "-p", "autostart:=false"]
  run:
    <<: *node
    depends_on: [sim, perturbation, planner, recorder]
    working_dir: /home/implant
    command: ["stack", "--attach", "--config", "${IMPLANT_CONFIG:-hopper_implant_motor}",
              "--steps", "${IMPLANT_STEPS:-1000}", "--no-progress", "--set", "foxglove=${IMPLANT_FOXGLOVE:-false}",
              "--set", "wait_for_viewer=${IMPLANT_WAIT_FOR_VIEWER:-false}"]

volumes:
  runs:
