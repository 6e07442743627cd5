# Budget of the paper's setting (centralised A2C, 8 flocks): 1M flock-steps, about 2.5 minutes
# on one core; evaluations every 100k show the collapse and recovery the paper saw (§5.2).
total_timesteps: 1000000
eval_every: 100000
checkpoint_every: 100000
