# @package _global_
# A swarm at any N (docs/model.md §2.8): the default world's density, 900 drones per km²
# (9 on 100 m × 100 m), on a square map cut into ~100 m tiles; each drone's trip is drawn in its
# own tile, so trips, t_max and the reward's length scales stay the default world's. At N = 9
# it is the default world. The flocking sum is cut at ε = 1e-6 (docs/model.md §3.1), and the
# observation is the relative frame, so a shared policy flies at any N (and the control is
# shared: one policy over 10^4 drones' joint observation is no policy at all).
env:
  control: shared
  density: 900
  tile: 100
  obs:
    frame: relative
reward:
  flock_tolerance: 1.0e-6
