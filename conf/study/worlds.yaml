# @package _global_
# The per-world study (`make study-worlds`, with conf/study/windy.yaml): the recommended shared
# PPO under `delivery`, N = 9, in every scenario, 5 training seeds each; each world's constant
# gains are tuned once and every trial is paired with them on the evaluation seeds. In the
# obstacle worlds the policy observes the nearest obstacle (env.obs.obstacles=auto).
defaults:
  - /shared
  - _self_

experiment: study-worlds
sweep: ["seed=range(5)", "scenario=uniform,crossing,corridor,nofly,city"]
