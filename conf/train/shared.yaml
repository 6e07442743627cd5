# Budget of the recommended experiment (shared PPO, 8 flocks × 9 drones = 72 slots):
# 6M drone-steps, about 3.5 minutes on one core; evaluations and checkpoints every 500k.
total_timesteps: 6000000
eval_every: 500000
checkpoint_every: 500000
