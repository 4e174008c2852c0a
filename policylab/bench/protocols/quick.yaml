# The paper's protocol scaled down for quick checks of the basic suite (9 algorithms x 5 tasks
# x 5 seeds on a few cores): the same tasks, horizons, discounts and presets, fewer samples per
# iteration and fewer iterations. Numbers here are not comparable with Table 1's.
description: >-
  paper x 0.05 samples per iteration and x 0.05 iterations (2,500 x 25 on the basic tasks);
  DDPG 10 epochs of 1,000 steps; CEM 20 candidates; CMA-ES on a 32-unit policy.
extends: paper
scale:
  batch_size:
    value: 0.05
    source: "ours: 50,000 -> 2,500 samples per iteration (5 paths of 500 steps)"
  iterations:
    value: 0.05
    source: "ours: 500 -> 25 iterations (62,500 steps per run on the basic tasks)"
  categories: [basic, locomotion, partially-observable, hierarchical]
categories:
  classic:
    batch_size:
      value: 2000
      source: "ours: a few paths per iteration of Gymnasium's classic tasks"
    iterations:
      value: 25
      source: "ours: 50,000 steps per run, a quick check"
# The committed quick runs (benchmarks/results/duan2016/quick.db) ran rllab's released tasks;
# keeping them keeps that store resuming. The paper protocol's variants: policylab bench --tasks.
tasks: {}
algorithms:
  reinforce:
    kind: batch
    options:
      bootstrap_truncated: {value: true, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
  rwr:
    kind: batch
    options:
      bootstrap_truncated: {value: true, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
      fit_passes: {value: whole, source: "ours: the committed quick store's RWR runs ran the whole-batch passes; the paper protocol's row blocks would reproduce them only to float rounding"}
  reps:
    kind: batch
    options:
      fit_passes: {value: whole, source: "ours: the committed quick store's REPS runs ran the whole-batch passes; the paper protocol's row blocks would reproduce them only to float rounding"}
  trpo:
    kind: batch
    options:
      bootstrap_truncated: {value: true, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
      fvp_subsample: {value: 1.0, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
  tnpg:
    kind: batch
    options:
      bootstrap_truncated: {value: true, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
      fvp_subsample: {value: 1.0, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
      passes: {value: torch, source: "ours: the committed quick store's TNPG runs ran the torch passes; the paper protocol's NumPy passes would reproduce them only in statistics (float32 CG at damping 1e-5 is rounding-dominated)"}
  ddpg:
    kind: ddpg
    iterations:
      value: 10
      source: "ours: 10 epochs of 1,000 steps (paper: rllab's 200)"
    batch_size:
      value: 1000
      source: "rllab algos/ddpg.py epoch_length=1000"
    options:
      learning_starts:
        value: 1000
        source: "ours: 1,000 random steps before learning (paper: rllab's min_pool_size 10,000 does not fit a 10,000-step budget)"
      actor_learning_rate: {value: 1.0e-4, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
      update: {value: numpy, source: "ours, as the paper protocol: the written-out passes on NumPy's pinned OpenBLAS, ~2.3x the torch update at the 400-300 networks (benchmarks/ddpg_update.py), equal to it to float rounding; the committed quick store's DDPG runs were rerun with it (policylab bench --rerun, 2026-12-22)"}
      init: {value: torch, source: "ours: the committed quick store's DDPG runs started from nn.Linear's initialisation, before the paper protocol took rllab 450f0f7's; kept so it resumes"}
      warmup: {value: uniform, source: "ours: the committed quick store's DDPG runs filled the replay with uniform random actions, before the paper protocol took rllab 450f0f7's noisy-policy fill; kept so it resumes"}
      report: {value: training, source: "ours: the committed quick store's DDPG runs reported their training episodes, before the paper protocol took rllab 450f0f7's noise-free evaluation; kept so it resumes"}
  cem:
    kind: blackbox
    iteration: {value: population, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran with one population an iteration before the paper protocol took rllab's batch_size criterion; kept so it resumes"}
    options:
      popsize:
        value: 20
        source: "ours: 20 candidates so CEM gets about 6 iterations of 500-step episodes in 62,500 steps (paper: 100)"
      elite_frac:
        value: 0.1
        source: "ours: 2 elites of 20 (paper: 5 % of 100)"
      fitness: {value: undiscounted, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
  cmaes:
    kind: blackbox
    iteration: {value: population, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran with one population an iteration before the paper protocol took rllab's batch_size criterion; kept so it resumes"}
    options:
      fitness: {value: undiscounted, source: "ours: the committed quick store (benchmarks/results/duan2016/quick.db) ran before the paper protocol took rllab 450f0f7's setting; kept so it resumes"}
      sigma_adaptation: {value: auto, source: "ours: the committed quick store ran cma's own choice (TPA from 300 parameters, CSA below) before the paper protocol took rllab's bundled cma's CSA; kept so it resumes"}
      hidden:
        value: [32]
        source: "ours: one hidden layer of 32 (about 200 parameters on Cart-Pole); full CMA-ES on the paper's 100-50-25 policy (about 6,700 parameters) costs minutes per covariance eigendecomposition (paper: 100-50-25)"
