# Default experiment: delivery reward, centralised PPO on the default world (SPEC §9).
# Every key not set here takes its schema default (flockctl/config/schema.py);
# `flockctl config show` prints the resolved config.
defaults:
  - env: default
  - scenario: uniform
  - reward: delivery
  - agent: ppo
  - train: default
  - eval: default
  - baseline: default
  - audit: default
  - _self_

experiment: default
