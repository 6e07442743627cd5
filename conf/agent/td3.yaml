# TD3: off-policy, twin critics and delayed policy updates.
algo: td3
learning_rate: 1.0e-3
gamma: 0.99
net_arch: [64, 64]
activation: relu
params:           # SB3 TD3 constructor arguments
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  tau: 0.005
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
