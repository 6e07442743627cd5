# Decentralised: one per-drone policy shared by all drones, delivery reward, PPO (docs/model.md §3.3).
defaults:
  - env: default
  - scenario: uniform
  - reward: delivery
  - agent: ppo
  - train: shared
  - eval: default
  - baseline: default
  - audit: default
  - _self_

experiment: shared
env:
  control: shared
