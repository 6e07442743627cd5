# Default experiment: the recommended setting — one PPO policy shared by every drone, under the
# delivery reward (arriving earlier is never worse), on the default world of 9 drones.
# It is conf/shared.yaml under the name `default`; every key not set there takes its schema
# default (flockctl/config/schema.py). `flockctl config show` prints the resolved config.
defaults:
  - shared
  - _self_

experiment: default
