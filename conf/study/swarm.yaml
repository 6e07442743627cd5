# @package _global_
# The scaling study (`make study-swarm`): the recommended shared PPO trained at N = 9 in the
# swarm world (conf/env/swarm.yaml; at N = 9 the default world, relative frame), uniform,
# crossing, nofly (its circles drawn per tile at larger N) and city (its blocks laid out in
# every tile), 3 training seeds each. Its report flies the policies at larger N beside
# constant gains re-tuned there (docs/results.md, "Scaling with N").
defaults:
  - /shared
  - override /env: swarm
  - _self_

experiment: study-swarm
sweep: ["seed=range(3)", "scenario=uniform,crossing,nofly,city"]
