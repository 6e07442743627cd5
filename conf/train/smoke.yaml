# Tiny budget that exercises training, evaluation and checkpoints in seconds.
total_timesteps: 256
n_envs: 2
eval_every: 128       # [timesteps]
eval_episodes: 1
checkpoint_every: 128 # [timesteps]
progress: false
