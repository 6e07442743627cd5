# @package _global_
# The windy world of the per-world study (`make study-worlds`): the recommended shared PPO on
# the uniform world under conf/env/windy.yaml's headwind and gusts, 5 training seeds. The
# drones sense the wind (env.obs.wind=true): a gain schedule can only answer what it observes,
# and the constant law it is paired with needs no observation.
defaults:
  - /shared
  - override /env: windy
  - _self_

experiment: study-windy
env:
  obs:
    wind: true
sweep: ["seed=range(5)"]
