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
# The policy starts at the task's tuned feedback law (docs/model.md §6.1), fitted by regression,
# rather than at its tuned constant law: the law is found at the simulator's speed, and in the
# corridor the learner then reaches in 46 s the return today's constant start reaches at its
# 6M-step budget (benchmarks/learning_speed.py, docs/performance.md "Time to a return"). Every tune of
# this experiment therefore tunes the feedback law after the constant one. The first 1M steps
# train the critic alone (train.critic_warmup): from the fitted start the no-fly learner then
# reached that return in 122 s rather than 187 s.
agent:
  init_gains: feedback
baseline:
  law: feedback
train:
  critic_warmup: 1000000
