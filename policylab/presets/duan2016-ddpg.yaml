# DDPG as Duan et al. 2016 ran it (rllab algos/ddpg.py, after Lillicrap et al. 2015).
# Differences that remain: rllab fills its first 10,000 replay transitions with the noisy policy
# and initialises its networks as Lasagne does (options warmup: policy and init: rllab, which
# the paper protocol sets; this preset keeps policylab's defaults so stores made with it resume);
# rllab feeds the action to the critic's second layer, policylab's critic takes (s, a) at its input.
description: >-
  Duan et al. 2016's DDPG: actor and critic MLPs 400-300 ReLU, rewards scaled by 0.1,
  minibatch 32, target rate 0.001, Adam 1e-4 (actor) and 1e-3 (critic), Ornstein-Uhlenbeck
  exploration with theta 0.15 and sigma 0.3.
applies_to: [ddpg]
settings:
  hidden: [400, 300]
  activation: relu
  reward_scale: 0.1
  batch_size: 32
  tau: 0.001
  actor_learning_rate: 1.0e-4
  critic_learning_rate: 1.0e-3
  noise_type: ou
  exploration_noise: 0.3
  ou_theta: 0.15
  ou_dt: 1.0
  gamma: 0.99
  buffer_size: 1000000
  learning_starts: 10000
  train_frequency: 1
  gradient_steps: 1
  log_interval: 1000
optional: []
sources:
  hidden: "paper (experimental setup): actor and critic with hidden layers of 400 and 300 units (as Lillicrap et al. 2015)"
  activation: "paper (experimental setup) / Lillicrap et al. 2015: ReLU hidden units"
  reward_scale: "paper (experimental setup): rewards scaled by 0.1 for DDPG; rllab algos/ddpg.py scale_reward"
  batch_size: "rllab algos/ddpg.py batch_size=32"
  tau: "rllab algos/ddpg.py soft_target_tau=0.001"
  actor_learning_rate: "rllab algos/ddpg.py policy_learning_rate=1e-4"
  critic_learning_rate: "rllab algos/ddpg.py qf_learning_rate=1e-3"
  noise_type: "rllab exploration_strategies/ou_strategy.py (OUStrategy, the paper's exploration)"
  exploration_noise: "rllab exploration_strategies/ou_strategy.py sigma=0.3"
  ou_theta: "rllab exploration_strategies/ou_strategy.py theta=0.15"
  ou_dt: "rllab exploration_strategies/ou_strategy.py evolve_state: x += theta (mu - x) + sigma N(0, 1), i.e. dt = 1 per step"
  gamma: "rllab algos/ddpg.py discount=0.99"
  buffer_size: "rllab algos/ddpg.py replay_pool_size=1000000"
  learning_starts: "rllab algos/ddpg.py min_pool_size=10000"
  train_frequency: "rllab algos/ddpg.py: an update after every environment step"
  gradient_steps: "rllab algos/ddpg.py n_updates_per_sample=1"
  log_interval: "rllab algos/ddpg.py epoch_length=1000"
