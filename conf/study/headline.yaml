# @package _global_
# The headline study (`make study`, docs/results.md): the recommended shared PPO under
# `delivery`, N = 9, in
# the uniform and the crossing world, 5 training seeds each; every cell's constant gains are
# tuned once and each trial is paired with them on the evaluation seeds.
defaults:
  - /shared
  - _self_

experiment: study-headline
sweep: ["seed=range(5)", "scenario=uniform,crossing"]
