# The protocol of Duan et al. 2016 ("Benchmarking Deep Reinforcement Learning for Continuous
# Control", ICML) as data. Every number is {value, source}. A category sets, for each of its
# tasks: samples per iteration (batch_size), iterations, horizon (the longest path) and discount;
# `presets` names the policy/baseline preset of each algorithm kind (policylab/presets/).
# Budgets: batch and black-box methods get iterations x batch_size environment steps; DDPG gets
# its own budget (below). `skip` drops a column from a category (Table 1 prints none).
description: >-
  Duan et al. 2016 as far as the paper, its author and rllab's code state it: 50,000 samples
  per iteration, 500 iterations, horizon 500 (100 for the partially observable variants),
  discount 0.99; DDPG with rllab's defaults.
eval_episodes:
  value: 10
  source: "ours: the paper reports no final evaluation; 10 deterministic episodes after training"
checkpoint_every:
  value: 10
  source: "ours: iterations between checkpoints of each run (a killed run continues from there)"
categories:
  basic:
    batch_size:
      value: 50000
      source: "rllab issue #27: the supplementary material's Cart-Pole setting (batch 50,000); the author used 50,000 on locomotion (issue #119); rllab's code default is 5,000"
    iterations:
      value: 500
      source: "rllab algos/batch_polopt.py n_itr=500; the supplement as read in rllab issue #27"
    horizon:
      value: 500
      source: "paper (basic tasks): horizon 500 (Cart-Pole Balancing max is 10 x 500); rllab max_path_length=500"
    discount:
      value: 0.99
      source: "paper (experimental setup); rllab algos/batch_polopt.py discount=0.99"
    presets: {batch: duan2016-batch, blackbox: duan2016-batch, ddpg: duan2016-ddpg}
  locomotion:
    batch_size:
      value: 50000
      source: "the author in rllab issue #119: 'in the paper we used 50000' (Hopper TRPO)"
    iterations:
      value: 500
      source: "rllab algos/batch_polopt.py n_itr=500 (the paper's per-category count is in its supplement, not read)"
    horizon:
      value: 500
      source: "rllab's MuJoCo tasks: paths of at most 500 steps"
    discount:
      value: 0.99
      source: "paper (experimental setup)"
    presets: {batch: duan2016-batch, blackbox: duan2016-batch, ddpg: duan2016-ddpg}
  partially-observable:
    batch_size:
      value: 50000
      source: "not stated in the sources read; the basic tasks' 50,000 (the PO variants are the basic tasks' siblings)"
    iterations:
      value: 500
      source: "rllab algos/batch_polopt.py n_itr=500"
    horizon:
      value: 100
      source: "paper: horizon 100 for the partially observable variants (their Cart-Pole max is 10 x 100)"
    discount:
      value: 0.99
      source: "paper (experimental setup)"
    presets: {batch: duan2016-recurrent, blackbox: duan2016-recurrent, ddpg: duan2016-ddpg}
    skip:
      - ddpg   # Table 1 has no DDPG column for the partially observable rows
  hierarchical:
    batch_size:
      value: 50000
      source: "not stated in the sources read; the locomotion tasks' 50,000"
    iterations:
      value: 500
      source: "rllab algos/batch_polopt.py n_itr=500"
    horizon:
      value: 500
      source: "rllab's MuJoCo tasks: paths of at most 500 steps (the gather/maze tasks' own limit is not read)"
    discount:
      value: 0.99
      source: "paper (experimental setup)"
    presets: {batch: duan2016-batch, blackbox: duan2016-batch, ddpg: duan2016-ddpg}
  classic:
    batch_size:
      value: 5000
      source: "rllab algos/batch_polopt.py batch_size=5000 (classic control is not in the paper)"
    iterations:
      value: 100
      source: "ours: classic control is not in the paper; enough for these tasks to be learned"
    horizon:
      value: null
      source: "each Gymnasium task's own time limit (CartPole-v1 500, Pendulum-v1 200, ...)"
    discount:
      value: 0.99
      source: "paper (experimental setup)"
    presets: {batch: duan2016-batch, blackbox: duan2016-batch, ddpg: duan2016-ddpg}
tasks:
  # The variant of each task the paper's numbers support, where it differs from rllab's released
  # code (which stays the default of every id: `policylab bench --tasks "ID?key=value"` runs any
  # other). Evidence: bench/differences.yaml and benchmarks/results/duan2016/README.md.
  rllab/CartPoleBalancing-v0: &consistent_reset
    reset_mode:
      value: consistent
      source: "the paper's Random row: a uniform random policy scores 75.0 with the consistent reset and 64.0 with rllab's released one, against the paper's 77.1 (benchmarks/random_scale.py, results/duan2016/random_scale.md; likewise LS 74.4 / 62.4 vs 77.1, NO 101.8 / 78.8 vs 101.4, SI 70.2 / 58.8 vs 76.3)"
  rllab/CartPoleBalancing-LS-v0: *consistent_reset
  rllab/CartPoleBalancing-NO-v0: *consistent_reset
  rllab/CartPoleBalancing-SI-v0: *consistent_reset
  # The acrobots stay rllab's released +-50 N m model, which the learners' numbers support: TRPO
  # on it scores -315.7 +- 3.8 (seeds 0-4) against the paper's -326.0 +- 24.4, and -987.0 +-
  # 98.5 on the +-3 N m elbow that the Random row matches (this protocol's variant until 2026-12-22; those runs are in sweep
  # `variants` of the committed store). The Random row keeps a named difference
  # (differences.yaml): the paper's random acrobot behaves as if the elbow had +-3 N m.
algorithms:
  # kind: batch (num_envs x num_steps = batch_size), blackbox (a population; episodes cut at the
  # horizon) or ddpg (env steps, one gradient step per env step). preset: false = no preset;
  # presets: {category: name} replaces the category's preset for this algorithm.
  random: {kind: batch, preset: false}
  reinforce:
    kind: batch
    options:
      bootstrap_truncated: {value: false, source: "rllab 450f0f7 sampler/base.py process_samples (algos/batch_polopt.py): the value after every path end is 0, horizon cuts included, so a path cut at the horizon ends like a terminal one (policylab bootstraps a time-limit cut from the baseline unless told otherwise)"}
  tnpg:
    kind: batch
    # TNPG's step is already the full natural step, taken unconditionally (as rllab 450f0f7:
    # the one trial is always kept; later rllab rejects it when the loss does not improve).
    # Its length: rllab's sqrt(2δ / sᵀ(F+λI)s) equals ours, sqrt(2δ / gᵀs): conjugate gradient
    # from s₀ = 0 leaves its residual g − (F+λI)s orthogonal to s, so sᵀ(F+λI)s = gᵀs.
    options:
      bootstrap_truncated: {value: false, source: "rllab 450f0f7 sampler/base.py process_samples (algos/batch_polopt.py): the value after every path end is 0, horizon cuts included, so a path cut at the horizon ends like a terminal one (policylab bootstraps a time-limit cut from the baseline unless told otherwise)"}
      fvp_subsample:
        value: 0.1
        source: "rllab 450f0f7 (first public commit, two days after the paper) optimizers/conjugate_gradient_optimizer.py subsample_factor=0.1: the Fisher-vector products on 10% of the batch; 1.0 only from 8725118 (2016-09-29)"
      passes:
        value: numpy
        source: "ours, a speed path (outside the config hash): the step's full-batch passes (gradient, Fisher-vector products, the post-step surrogate and KL) through NumPy's pinned OpenBLAS instead of torch under MKL's reproducible branch (policylab/fast/npg.py): 1.57x the env steps/s on Cart-Pole Balancing and 1.34x on Mountain Car (benchmarks/npg_passes.py, one core, same process); each pass equal to autograd to float rounding (tests/unit/test_npg_numpy.py), the run's numbers not (the paper's damping 1e-5 makes float32 CG rounding-dominated on any path: the same statistics); chosen before any paper TNPG run, so every run of the column takes it (TRPO's column keeps the torch passes its runs started on)"
  rwr:
    kind: batch
    options:
      bootstrap_truncated: {value: false, source: "rllab 450f0f7 sampler/base.py process_samples (algos/batch_polopt.py): the value after every path end is 0, horizon cuts included, so a path cut at the horizon ends like a terminal one (policylab bootstraps a time-limit cut from the baseline unless told otherwise)"}
      fit_passes:
        value: blocked
        source: "ours, a speed path (outside the config hash): the L-BFGS fit's closed-form passes in row blocks of 2,048 that stay in cache (policylab/fast/lbfgs_passes.py), equal to the whole-batch passes to float rounding (tests/unit/test_lbfgs_passes.py), ~1.25x faster a loss-and-gradient pass at 50,000 rows on one core (benchmarks/paper_costs.py, docs/bench.md); chosen before any paper RWR run, so every run of the column takes it. rllab 450f0f7 ran these fits in Theano's default float64 on CPU (no floatX in its CPU Docker image; float32 only in gpu_Dockerfile): ours stay float32, as every policylab policy"
  reps:
    kind: batch
    # policylab's REPS has no recurrent policy: on the partially observable tasks it keeps the
    # feed-forward batch policy (the paper's REPS column there used rllab's recurrent one)
    presets: {partially-observable: duan2016-batch}
    options:
      fit_passes:
        value: blocked
        source: "ours, a speed path (outside the config hash): the L-BFGS fit's closed-form passes in row blocks of 2,048 that stay in cache (policylab/fast/lbfgs_passes.py), equal to the whole-batch passes to float rounding (tests/unit/test_lbfgs_passes.py), ~1.25x faster a loss-and-gradient pass at 50,000 rows on one core (benchmarks/paper_costs.py, docs/bench.md); chosen before any paper REPS run, so every run of the column takes it. rllab 450f0f7 ran these fits in Theano's default float64 on CPU (no floatX in its CPU Docker image; float32 only in gpu_Dockerfile): ours stay float32, as every policylab policy"
  trpo:
    kind: batch
    options:
      bootstrap_truncated: {value: false, source: "rllab 450f0f7 sampler/base.py process_samples (algos/batch_polopt.py): the value after every path end is 0, horizon cuts included, so a path cut at the horizon ends like a terminal one (policylab bootstraps a time-limit cut from the baseline unless told otherwise)"}
      fvp_subsample:
        value: 0.1
        source: "rllab 450f0f7 (first public commit, two days after the paper) optimizers/conjugate_gradient_optimizer.py subsample_factor=0.1: all 11 Fisher-vector products of an iteration on one 10% draw of the batch; gradient, losses and line search full-batch; 1.0 only from 8725118 (2016-09-29)"
  cem:
    kind: blackbox
    iteration:
      value: samples
      source: "rllab 450f0f7 algos/cem.py with batch_size set (the protocol's 50,000 samples per iteration, as every algorithm gets): run_collect draws vectors until their paths total batch_size steps (criterion 'samples', ~100 at 500-step paths, more when episodes end early); the 5 elites (int(n_samples 100 x best_frac 0.05)) from all of them; n_itr 500 such iterations"
    options:
      fitness:
        value: discounted
        source: "rllab 450f0f7 (first public commit) algos/cem.py: each sampled vector's fitness is its one path's discounted return from t = 0 (discount 0.99)"
  cmaes:
    kind: blackbox
    iteration:
      value: samples
      source: "rllab 450f0f7 algos/cma_es.py with batch_size set (the protocol's 50,000 samples per iteration, as every algorithm gets): es.ask in chunks until the paths total batch_size steps, all candidates up to that one told at once (cma weighs the mu best and the worst; ~100 at 500-step paths against popsize 30); n_itr 500 such iterations"
    options:
      fitness:
        value: discounted
        source: "rllab 450f0f7 (first public commit) algos/cma_es.py: fitness -(discounted return from t = 0) of one path per candidate (discount 0.99)"
      sigma_adaptation:
        value: csa
        source: "rllab 450f0f7 algos/cma_es_lib.py, its bundled cma 1.1.06: 'AdaptSigma' defaults to CMAAdaptSigmaCSA at every dimension; cma >= 2 switches to two-point adaptation (TPA) from 300 parameters (6,852 here), whose mean-shift pair allows one ask per tell, so the batch criterion's several asks stopped the run at its second iteration (RuntimeError 'Mean shift samples are expected but missing')"
  ddpg:
    kind: ddpg
    iterations:
      value: 200
      source: "rllab algos/ddpg.py n_epochs=200 (the paper states no other DDPG budget)"
    batch_size:
      value: 1000
      source: "rllab algos/ddpg.py epoch_length=1000 env steps per epoch (one iteration here); 200 x 1000 = 200,000 env steps, n_updates_per_sample=1 gradient step each"
    options:
      actor_learning_rate:
        value: 1.0e-3
        source: "rllab 450f0f7 algos/ddpg.py policy_learning_rate=1e-3 (1e-4 only from rll/rllab#181, 2017-11; the duan2016-ddpg preset keeps the later 1e-4 for users)"
      init:
        value: rllab
        source: "rllab 450f0f7 policies/deterministic_mlp_policy.py and q_functions/continuous_mlp_q_function.py: hidden_W_init=HeUniform() (Lasagne, gain 1: U(+-sqrt(3/fan_in))), hidden_b_init=Constant(0), output_W_init=output_b_init=Uniform(-3e-3, 3e-3); policylab's default is nn.Linear's"
      warmup:
        value: policy
        source: "rllab 450f0f7 algos/ddpg.py train(): every step acts with es.get_action (the OU-noised policy) and trains once pool.size >= min_pool_size; policylab's default fills the first learning_starts steps with uniform random actions"
      report:
        value: evaluation
        source: "rllab 450f0f7 algos/ddpg.py evaluate(), whose AverageReturn the paper reports: after each epoch, once the pool holds min_pool_size, whole paths of the policy without exploration noise (parallel_sampler.sample_paths, max_samples=eval_samples=10,000) until their lengths reach 10,000 steps; AverageReturn is their mean undiscounted return. policylab's default reports the noisy training episodes"
      update:
        value: numpy
        source: "ours, a speed path (outside the config hash): the update's passes through NumPy's pinned OpenBLAS, 2.3x the env steps/s of the torch update under MKL's reproducible branch (benchmarks/ddpg_update.py), equal to the autograd update to float rounding (tests/unit/test_ddpg_fast.py) and clearing the same slow learning test; chosen before any paper DDPG run, so every run of the column takes it"
