# Seconds-long run of the whole pipeline, for tests and CI.
defaults:
  - env: default
  - scenario: uniform
  - reward: delivery
  - agent: ppo
  - train: smoke
  - eval: default
  - baseline: default
  - audit: default
  - _self_

experiment: smoke
env:
  t_max: 100      # [steps]
eval:
  episodes: 2
baseline:
  tune_budget: 64   # candidates: a quick search, enough to exercise the tuner
  tune_population: 16
audit:
  episodes: 2
  loiter_until: 80  # [step] must stay below env.t_max for the loiterer to land
