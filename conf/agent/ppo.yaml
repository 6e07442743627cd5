# PPO with small networks, tuned on the recommended experiment (8 flocks × 9 drones = 72
# slots): 128-step rollouts (9,216 samples) in 8 minibatches of 1,152 (a target: the rollout
# is split evenly, see agents.even_minibatch), 5 epochs. The policy
# starts exactly at the static law it is compared with (agent.init_gains: reference: a
# tune's gains under --against or in a sweep cell, else baseline.gains) with exploration
# noise exp(-1) ≈ 0.37.
algo: ppo
learning_rate: 3.0e-4
gamma: 0.99
net_arch: [64, 64]
activation: tanh
init_gains: reference
params:           # SB3 PPO constructor arguments
  n_steps: 128
  batch_size: 1152
  n_epochs: 5
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
