# The paper's setup: its reward (constants corrected, docs/model.md §3.1), centralised A2C, sigmoid.
defaults:
  - env: default
  - scenario: uniform
  - reward: paper
  - agent: paper
  - train: paper
  - eval: default
  - baseline: default
  - audit: default
  - _self_

experiment: paper
env:
  control: central
