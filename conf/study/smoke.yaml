# @package _global_
# Two seconds-long seeds of the smoke experiment: the sweep and report machinery end to end.
defaults:
  - /smoke
  - _self_

experiment: study-smoke
sweep: ["seed=range(2)"]
