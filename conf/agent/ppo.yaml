# PPO with small networks, tuned on the recommended experiment (8 flocks × 9 drones = 72
# slots): 128-step rollouts (9,216 samples) in 8 minibatches of 1,152 (a target: the rollout
# is split evenly, see agents.even_minibatch), 5 epochs. The policy
# starts exactly at the static law it is compared with (agent.init_gains: reference: a
# tune's gains under --against or in a sweep cell, else baseline.gains). Its actions are
# tanh-squashed (agent.distribution: squashed, docs/model.md §5.1): nothing is clipped, so the
# rollouts fly the law eval judges, with exploration noise e^-2 before the squash, the largest
# of those measured whose sampled start is within 5 % of its mean in every world
# (benchmarks/exploration.py).
algo: ppo
learning_rate: 3.0e-4
gamma: 0.99
net_arch: [64, 64]
activation: tanh
init_gains: reference
distribution: squashed
log_std_init: -2.0
params:           # SB3 PPO constructor arguments
  n_steps: 128
  batch_size: 1152
  n_epochs: 5
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
