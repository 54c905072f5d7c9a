# The README's main job (these are also the built-in defaults of implant-run).
environment: Hopper
method: implant          # implant | policy | reward_only | expert
bundle: ""               # "" = models/hopper/gail (models/hopper/expert for method expert)
budget: 0                # 0 = the paper's B for the environment (Hopper 20)
horizon: -1              # -1 = the paper's H (Hopper 50)
episodes: 1
max_episode_steps: 1000
mode: lockstep
perturbation:
  kind: motor            # none | motor | transition | action_nuisance | state_nuisance
  sigma: 0.1
  mode: test
  seed: 0
record: true
