# Tiny budget that exercises training, evaluation and checkpoints in seconds.
total_timesteps: 256
n_envs: 2
eval_every: 1024      # [timesteps] (drone-steps under shared: 18 a step here)
eval_episodes: 1
checkpoint_every: 1024 # [timesteps]
progress: false
