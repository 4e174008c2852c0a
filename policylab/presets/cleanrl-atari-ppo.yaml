# PPO on Atari as CleanRL's ppo_atari.py runs it (Huang et al. 2022, "The 37 Implementation
# Details of PPO"): the zoo's numbers, with the clip range constant and the value loss clipped.
# CleanRL wraps BreakoutNoFrameskip-v4 with Noop(30), MaxAndSkip(4), EpisodicLife, FireReset,
# ClipReward, Resize 84, Gray, FrameStack 4; Adam eps 1e-5 (policylab's PPO uses it too).
description: >-
  CleanRL's ppo_atari.py: 8 envs x 128 steps, 4 epochs of 4 minibatches, Adam 2.5e-4 annealed
  linearly, clip 0.1 constant, value clipping on, gamma 0.99, lambda 0.95, entropy 0.01, value
  0.5, gradient norm 0.5, normalized advantages, 10M steps, clipped rewards, life loss as
  terminal.
extends: zoo-atari-ppo
applies_to: [ppo]
settings:
  anneal_clip: false
  clip_vloss: true
sources:
  total_timesteps: "CleanRL ppo_atari.py total_timesteps=10000000"
  num_envs: "CleanRL ppo_atari.py num_envs=8"
  num_steps: "CleanRL ppo_atari.py num_steps=128"
  num_minibatches: "CleanRL ppo_atari.py num_minibatches=4"
  update_epochs: "CleanRL ppo_atari.py update_epochs=4"
  learning_rate: "CleanRL ppo_atari.py learning_rate=2.5e-4"
  anneal_lr: "CleanRL ppo_atari.py anneal_lr=True"
  clip_eps: "CleanRL ppo_atari.py clip_coef=0.1"
  anneal_clip: "CleanRL ppo_atari.py: clip_coef is constant"
  clip_vloss: "CleanRL ppo_atari.py clip_vloss=True"
  gamma: "CleanRL ppo_atari.py gamma=0.99"
  gae_lambda: "CleanRL ppo_atari.py gae_lambda=0.95"
  ent_coef: "CleanRL ppo_atari.py ent_coef=0.01"
  vf_coef: "CleanRL ppo_atari.py vf_coef=0.5"
  max_grad_norm: "CleanRL ppo_atari.py max_grad_norm=0.5"
  norm_adv: "CleanRL ppo_atari.py norm_adv=True (per minibatch)"
  clip_reward: "CleanRL ppo_atari.py: ClipRewardEnv"
  terminal_on_life_loss: "CleanRL ppo_atari.py: EpisodicLifeEnv"
