# The paper's learner: A2C with sigmoid hidden units.
algo: a2c
learning_rate: 7.0e-4
gamma: 0.99
net_arch: [64, 64]
activation: sigmoid
params:           # SB3 A2C constructor arguments
  n_steps: 8
  gae_lambda: 1.0
  ent_coef: 0.0
