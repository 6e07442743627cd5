# SAC: off-policy, entropy-regularised; replay buffer sized for small budgets.
algo: sac
learning_rate: 3.0e-4
gamma: 0.99
net_arch: [64, 64]
activation: relu
params:           # SB3 SAC constructor arguments
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
