# Budget of the recommended experiment (shared PPO, 8 flocks × 9 drones = 72 slots): it trains
# until the periodic evaluations (every 500k drone-steps) stop improving — the best of them
# gained less than 0.5 over the last 3 (flockctl.learn.stopping) — with 6M drone-steps as the
# cap; checkpoints every 500k. A run whose gain schedule has nothing to find stops at 1.5M.
total_timesteps: 6000000
until: plateau
plateau_patience: 3
plateau_tolerance: 0.5
eval_every: 500000
checkpoint_every: 500000
