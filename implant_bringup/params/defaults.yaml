# Every node's parameters and defaults (generated from the node specs: python -m implant_bringup.params)
# Use with: implant_sim_node --ros-args --params-file defaults.yaml (each node reads its own section).
implant_sim:
  ros__parameters:
    environment: "Hopper"  # the environment to simulate (one of Hopper, HalfCheetah, Walker2d, Ant, Humanoid, or a task file's path (docs/your-robot.md))
    seed: 0  # seed of the first episode's initial state (later episodes continue it) (>= 0)
    mode: "lockstep"  # lockstep (step once per command) or realtime (wall-clock rate) (one of lockstep, realtime)
    real_time_factor: 1.0  # realtime mode: sim seconds per wall second (>= 0.001, <= 1000)
    max_episode_steps: 1000  # steps after which an episode is truncated (>= 1)
    auto_reset: true  # start the next episode when one ends
    episodes: 0  # episodes to run from the last reset request: once that many have ended the simulator holds instead of starting another, so a run ends on its last episode's last step (0: no limit) (>= 0)
    command_joints: [""]  # actuator names in command order ([''] = model order)
    expect_state_perturbation: false  # lockstep: also wait for each step's state perturbation
    resend_after: 1.0  # lockstep: seconds without a command after which the waiting state is published again (a message lost to a late discovery match costs this much, never the run) (>= 0.05)
    publish_markers: true  # publish the robot as visualization_msgs/MarkerArray on sim/robot_markers every step (only while someone subscribes: a viewer, the recorder)
    start_on_reset: false  # the first episode starts with a sim/reset request, not at activation: the simulator activates holding, as after a run's last episode (a lifecycle manager may then bring every node up before the run's seeded reset)
    start_on_command: true  # realtime: an episode's clock starts with its first command (the robot waits for its controller) instead of at once with the initial hold of zeros
    autostart: true  # configure and activate at start (false: wait for a lifecycle manager)
    diagnostics_period: 1.0  # seconds between /diagnostics messages (>= 0.01)
implant_perturbation:
  ros__parameters:
    environment: "Hopper"  # the environment of the simulator (one of Hopper, HalfCheetah, Walker2d, Ant, Humanoid, or a task file's path (docs/your-robot.md))
    kind: "none"  # what to inject (changeable at run time) (one of none, motor, transition, action_nuisance, state_nuisance)
    sigma: 0.0  # noise standard deviation for motor and transition noise (>= 0)
    threshold: -1.0  # forward velocity of the state-nuisance flag (-1 = the environment's)
    mode: "test"  # nuisance mode: train (confounded) or test (confounding removed) (one of train, test)
    seed: 0  # seed of the noise generator (>= 0)
    enabled: true  # false passes everything through unchanged
    per_state_transition_noise: false  # real time: draw transition noise for every state the simulator publishes (lockstep: one with each command, which the simulator waits for)
    autostart: true  # configure and activate at start (false: wait for a lifecycle manager)
    diagnostics_period: 1.0  # seconds between /diagnostics messages (>= 0.01)
implant_planner:
  ros__parameters:
    bundle: ""  # model bundle folder (models/<env>/<agent>); required
    environment: ""  # environment the bundle must be for ('' = the bundle's) (one of Hopper, HalfCheetah, Walker2d, Ant, Humanoid, or a task file's path (docs/your-robot.md))
    method: "implant"  # decision method (one of implant, policy, reward_only, expert)
    budget: 0  # B, candidate first actions (0 = the paper's default for the environment) (>= 0)
    horizon: -1  # H, rollout steps (-1 = the paper's default; 0 = value only) (>= -1)
    gamma: -1.0  # discount of the return estimate (-1 = the bundle's training discount) (>= -1, <= 1)
    rollout_policy: "mean"  # actions after the first (one of mean, sample, uniform, mixture)
    mixture_prob: 0.5  # policy-sample probability of the mixture rollout policy (>= 0, <= 1)
    seed: 0  # seed of the candidate and rollout sampling (>= 0)
    threads: 2  # MuJoCo batch threads (0 = all cores) (>= 0)
    numerics: "auto"  # how the networks are evaluated: portable (the same bits on every machine), native (faster, machine-dependent last bits), auto = portable in lockstep, native in realtime (one of auto, portable, native)
    deadline_ms: 0.0  # planning deadline in ms (0 = none in lockstep; deadline_fraction of the period in real time) (>= 0)
    deadline_fallback: "best_so_far"  # what a late decision returns (one of policy_mean, best_so_far)
    mode: "lockstep"  # lockstep (one full plan per state) or realtime (anytime, on a thread of its own) (one of lockstep, realtime)
    real_time_factor: 1.0  # realtime: the simulator's real-time factor (the period is dt / factor) (>= 0.001, <= 1000)
    deadline_fraction: 0.9  # realtime: the default deadline as a fraction of the period (>= 0.01, <= 1)
    warm_start: true  # realtime: candidate 0 is the previous best plan, shifted
    latency_compensation: true  # realtime: plan from the state predicted for when the action acts
    adaptive_horizon: true  # realtime: fit the horizon to the deadline (at most 'horizon')
    preempt: true  # realtime: a newer state stops the plan in progress (its best candidate is sent)
    policy_first: false  # realtime: send the policy's action for each state before planning (a plan on time supersedes it; a late one leaves the simulator the policy's answer to the newest state instead of the rest of the previous plan)
    degrade_when_late: true  # realtime: when most recent plans missed their deadline, answer with the policy (planning again one decision in ten to see whether plans fit again)
    publish_candidates: true  # draw decisions' candidate rollouts on planner/candidates
    candidate_markers_period: 0.1  # seconds between two decisions drawn on planner/candidates (0: every decision; published only while someone subscribes) (>= 0)
    transport_ms: 3.0  # realtime: allowance for the state's and the action's trips, until the simulator's measurements come in (>= 0)
    autostart: true  # configure and activate at start (false: wait for a lifecycle manager)
    diagnostics_period: 1.0  # seconds between /diagnostics messages (>= 0.01)
implant_recorder:
  ros__parameters:
    output: "run.mcap"  # the .mcap file to write (its folder becomes a rosbag2 bag)
    topics: [""]  # topics to record ([''] = every topic)
    exclude: [""]  # topics not to record
    compression: "zstd"  # chunk compression (one of zstd, lz4, none)
    flush_period: 0.5  # seconds between chunk flushes (the most a kill loses) (>= 0.01)
    discovery_period: 0.1  # seconds between looks for new topics (>= 0.01)
    poll_period: 0.02  # seconds between takes of what waits in the subscriptions (>= 0.001, <= 1)
    run_metadata: "{}"  # JSON object stored as the MCAP metadata record implant_run
    drain_period: 0.1  # at deactivate, seconds without a new message that end the recording (what the nodes brought down just before sent may still be on its way; at most 2 s in all; 0: none) (>= 0, <= 2)
    autostart: true  # configure and activate at start (false: wait for a lifecycle manager)
    diagnostics_period: 1.0  # seconds between /diagnostics messages (>= 0.01)
implant_foxglove_bridge:
  ros__parameters:
    host: "127.0.0.1"  # address to listen on (127.0.0.1: this machine only; 0.0.0.0: every interface, e.g. in a container whose port is published)
    port: 8765  # TCP port of the WebSocket server (0: one the system picks, logged) (>= 0, <= 65535)
    topics: [""]  # topics to serve ([''] = every topic)
    exclude: [""]  # topics not to serve
    backlog: 1024  # messages queued per client before its oldest are dropped (a slow client) (>= 1, <= 1e+06)
    discovery_period: 0.25  # seconds between looks for new topics and client subscriptions (>= 0.01)
    poll_period: 0.02  # seconds between takes of what waits in the subscriptions (>= 0.001, <= 1)
    client_publish: false  # let clients publish (CDR) on the client_publish_topics, e.g. a joystick or Foxglove's Publish panel on sim/commands (false: read-only)
    client_publish_topics: ["sim/commands"]  # the topics clients may publish on, with client_publish
    autostart: true  # configure and activate at start (false: wait for a lifecycle manager)
    diagnostics_period: 1.0  # seconds between /diagnostics messages (>= 0.01)
