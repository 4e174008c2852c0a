# DQN on Atari as rl-baselines3-zoo trains it (hyperparams/dqn.yml, the `atari` entry) on
# Stable-Baselines3's DQN; keys the yml leaves out are SB3 2.x defaults (dqn/dqn.py), and the env
# is SB3's AtariWrapper (common/atari_wrappers.py) with its defaults. The zoo runs the
# *NoFrameskip-v4 ids (no sticky actions); with ALE/*-v5 ids sticky actions are on.
description: >-
  RL-Zoo's Atari DQN: 10M steps, replay 100,000, Adam 1e-4, minibatch 32, 100,000 random
  steps first, target network every 1,000 steps, one update every 4 steps, epsilon 1 to 0.01
  over the first 10%, Huber loss, gradient norm 10, clipped rewards, life loss as terminal.
applies_to: [dqn]
settings:
  total_timesteps: 10000000
  num_envs: 1
  buffer_size: 100000
  learning_rate: 1.0e-4
  anneal_lr: false
  optimizer: adam
  batch_size: 32
  learning_starts: 100000
  target_network_frequency: 1000
  tau: 1.0
  train_frequency: 4
  gradient_steps: 1
  exploration_fraction: 0.1
  start_e: 1.0
  end_e: 0.01
  gamma: 0.99
  max_grad_norm: 10.0
  loss: huber
  n_step: 1
  double: false
  dueling: false
  clip_reward: true
  terminal_on_life_loss: true
optional: []
sources:
  total_timesteps: "zoo hyperparams/dqn.yml atari: n_timesteps 1e7"
  num_envs: "zoo: n_envs defaults to 1"
  buffer_size: "zoo hyperparams/dqn.yml atari: buffer_size 100000"
  learning_rate: "zoo hyperparams/dqn.yml atari: learning_rate 1e-4"
  anneal_lr: "zoo hyperparams/dqn.yml atari: a constant learning rate"
  optimizer: "SB3 DQN: Adam (the policy's default optimizer_class)"
  batch_size: "zoo hyperparams/dqn.yml atari: batch_size 32"
  learning_starts: "zoo hyperparams/dqn.yml atari: learning_starts 100000"
  target_network_frequency: "zoo hyperparams/dqn.yml atari: target_update_interval 1000"
  tau: "SB3 DQN default tau=1.0 (hard copy)"
  train_frequency: "zoo hyperparams/dqn.yml atari: train_freq 4"
  gradient_steps: "zoo hyperparams/dqn.yml atari: gradient_steps 1"
  exploration_fraction: "zoo hyperparams/dqn.yml atari: exploration_fraction 0.1"
  start_e: "SB3 DQN default exploration_initial_eps=1.0"
  end_e: "zoo hyperparams/dqn.yml atari: exploration_final_eps 0.01"
  gamma: "SB3 DQN default gamma=0.99"
  max_grad_norm: "SB3 DQN default max_grad_norm=10"
  loss: "SB3 DQN: F.smooth_l1_loss (Huber)"
  n_step: "SB3 DQN: one-step targets"
  double: "SB3 DQN: max over the target network"
  dueling: "SB3 DQN: QNetwork with one linear output per action"
  clip_reward: "SB3 AtariWrapper default clip_reward=True (sign)"
  terminal_on_life_loss: "SB3 AtariWrapper default terminal_on_life_loss=True (EpisodicLifeEnv)"
