# DQN as Mnih et al. 2015 ran it on Atari (Nature 518, Methods and Extended Data Table 1), with
# DeepMind's released DQN 3.0 code (run_gpu, dqn/NeuralQLearner.lua, dqn/train_agent.lua) to fix
# units: its counters (epsilon schedule, replay start, target period, budget) count agent steps.
# Differences that remain: policylab's epsilon decays from step 0, DQN 3.0's after the replay
# start; PyTorch's centred RMSProp adds its 0.01 outside the square root, DQN 3.0 inside; DQN 3.0
# evaluates with epsilon 0.05, policylab's agent.evaluate greedily; the v5 ids add sticky actions.
description: >-
  Mnih et al. 2015's Nature DQN: the Nature CNN on 4 stacked 84x84 frames, replay of 1M
  transitions, minibatch 32, target network every 10,000 steps, one update every 4 steps,
  centred RMSProp 2.5e-4, epsilon 1 to 0.1 over 1M steps, 50,000 random steps first, Huber
  (TD-error clipping), clipped rewards, life loss as terminal, 50M steps.
applies_to: [dqn]
settings:
  total_timesteps: 50000000
  num_envs: 1
  buffer_size: 1000000
  batch_size: 32
  target_network_frequency: 10000
  tau: 1.0
  gamma: 0.99
  train_frequency: 4
  gradient_steps: 1
  optimizer: rmsprop
  learning_rate: 2.5e-4
  anneal_lr: false
  start_e: 1.0
  end_e: 0.1
  exploration_fraction: 0.02
  learning_starts: 50000
  loss: huber
  max_grad_norm: 1.0e+10
  n_step: 1
  double: false
  dueling: false
  clip_reward: true
  terminal_on_life_loss: true
optional: []
sources:
  total_timesteps: "DQN 3.0 run_gpu steps=50000000 (agent steps, 200M frames)"
  num_envs: "Mnih et al. 2015: one emulator"
  buffer_size: "Extended Data Table 1: replay memory size 1,000,000"
  batch_size: "Extended Data Table 1: minibatch size 32"
  target_network_frequency: "Extended Data Table 1: target network update frequency 10,000 (DQN 3.0 target_q=10000 steps)"
  tau: "Mnih et al. 2015: the target network is a copy of the online one"
  gamma: "Extended Data Table 1: discount factor 0.99"
  train_frequency: "Extended Data Table 1: update frequency 4"
  gradient_steps: "Extended Data Table 1: one minibatch update per update"
  optimizer: "Extended Data Table 1: RMSProp, gradient and squared-gradient momentum 0.95, min squared gradient 0.01 (DQN 3.0: centred RMSProp)"
  learning_rate: "Extended Data Table 1: learning rate 0.00025"
  anneal_lr: "Extended Data Table 1: a constant learning rate"
  start_e: "Extended Data Table 1: initial exploration 1"
  end_e: "Extended Data Table 1: final exploration 0.1"
  exploration_fraction: "Extended Data Table 1: final exploration frame 1,000,000 (DQN 3.0 ep_endt=1000000 steps) of 50M steps"
  learning_starts: "Extended Data Table 1: replay start size 50,000 (DQN 3.0 learn_start=50000)"
  loss: "Mnih et al. 2015 Methods: the error term clipped to [-1, 1], i.e. the Huber loss's gradient"
  max_grad_norm: "Mnih et al. 2015: no gradient-norm clipping (a norm this large never clips)"
  n_step: "Mnih et al. 2015: one-step Q-learning targets"
  double: "Mnih et al. 2015: max over the target network (Double DQN came later)"
  dueling: "Mnih et al. 2015: one linear output per action"
  clip_reward: "Mnih et al. 2015 Methods: rewards clipped to -1, 0, 1 during training"
  terminal_on_life_loss: "Mnih et al. 2015 Methods: the lives counter marks the end of an episode during training"
