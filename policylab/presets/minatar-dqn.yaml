# DQN on MinAtar as Young & Tian 2019 ran it (arXiv:1903.03176; the repo's examples/dqn.py).
# MinAtar has no frame skip: a frame is a step. Difference that remains: policylab's epsilon
# decays from step 0, examples/dqn.py's from the end of the replay start (5,000 steps later).
# examples/dqn.py acts with all six actions (env.num_actions()): the MinAtar/<Game>-v0 ids.
description: >-
  Young & Tian 2019's MinAtar DQN: the MinAtar CNN (16 3x3 filters, 128 units), replay
  100,000, minibatch 32, target network every 1,000 frames, an update every frame, centred
  RMSProp 2.5e-4 (alpha 0.95, eps 0.01), epsilon 1 to 0.1 over 100,000 frames, 5,000 random
  frames first, Huber loss, 5M frames.
applies_to: [dqn]
settings:
  total_timesteps: 5000000
  num_envs: 1
  buffer_size: 100000
  batch_size: 32
  target_network_frequency: 1000
  tau: 1.0
  train_frequency: 1
  gradient_steps: 1
  learning_starts: 5000
  start_e: 1.0
  end_e: 0.1
  exploration_fraction: 0.02
  optimizer: rmsprop
  learning_rate: 2.5e-4
  anneal_lr: false
  gamma: 0.99
  loss: huber
  max_grad_norm: 1.0e+10
  n_step: 1
  double: false
  dueling: false
optional: []
sources:
  total_timesteps: "MinAtar examples/dqn.py NUM_FRAMES=5000000"
  num_envs: "MinAtar examples/dqn.py: one environment"
  buffer_size: "MinAtar examples/dqn.py REPLAY_BUFFER_SIZE=100000"
  batch_size: "MinAtar examples/dqn.py BATCH_SIZE=32"
  target_network_frequency: "MinAtar examples/dqn.py TARGET_NETWORK_UPDATE_FREQ=1000"
  tau: "MinAtar examples/dqn.py: the target network is loaded from the online one"
  train_frequency: "MinAtar examples/dqn.py TRAINING_FREQ=1"
  gradient_steps: "MinAtar examples/dqn.py: one minibatch per update"
  learning_starts: "MinAtar examples/dqn.py REPLAY_START_SIZE=5000"
  start_e: "MinAtar examples/dqn.py INIT_EPSILON=1.0"
  end_e: "MinAtar examples/dqn.py END_EPSILON=0.1"
  exploration_fraction: "MinAtar examples/dqn.py FIRST_N_FRAMES=100000 of 5M frames"
  optimizer: "MinAtar examples/dqn.py: torch.optim.RMSprop(alpha=0.95, eps=0.01, centered=True)"
  learning_rate: "MinAtar examples/dqn.py STEP_SIZE=0.00025"
  anneal_lr: "MinAtar examples/dqn.py: a constant step size"
  gamma: "MinAtar examples/dqn.py GAMMA=0.99"
  loss: "MinAtar examples/dqn.py: f.smooth_l1_loss (Huber)"
  max_grad_norm: "MinAtar examples/dqn.py: no gradient clipping (a norm this large never clips)"
  n_step: "MinAtar examples/dqn.py: one-step targets"
  double: "MinAtar examples/dqn.py: max over the target network"
  dueling: "MinAtar examples/dqn.py: one linear output per action"
