# PPO with small networks; rollout of n_steps per flock, n_steps × train.n_envs per update.
algo: ppo
learning_rate: 3.0e-4
gamma: 0.99
net_arch: [64, 64]
activation: tanh
params:           # SB3 PPO constructor arguments
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
