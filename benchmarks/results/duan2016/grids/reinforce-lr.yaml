# REINFORCE's step size, tuned as the paper tuned every algorithm: each value on the basic
# group's starred tasks (Cart-Pole Swing-Up, Double Inverted Pendulum), 5 seeds, chosen by
# mean - std of the metric (policylab bench --grid; docs/bench.md). rllab's default is Adam 1e-3.
reinforce:
  learning_rate: [1.0e-3, 3.0e-3, 1.0e-2, 3.0e-2]
