# Differences between our tasks and the ones Duan et al. (2016) ran that we can name and have
# measured. `policylab report` marks a cell outside the paper's mean +- 2 std that one of these
# covers as explained and prints the note under the table (policylab/bench/differences.py).
# Each entry: tasks (ids), algos (columns; "*" for all), note (one sentence), evidence (what was
# measured, how to redo it), and optionally fixed_by: the task options (ID?key=value) of the
# variant that removes the difference — runs made with them (the paper protocol runs the
# variants the evidence supports: protocols/paper.yaml, `tasks`) are not covered by the entry;
# runs of rllab's released tasks (the quick protocol) are. Protocol differences (a smaller budget than the paper's) are found
# from the runs themselves and need no entry.
differences:
  - tasks: [rllab/AcrobotSwingUp-v0, rllab/AcrobotSwingUp-LS-v0, rllab/AcrobotSwingUp-NO-v0,
            rllab/AcrobotSwingUp-SI-v0]
    algos: [random]
    note: >-
      The paper's random acrobot matches elbow torques of about 3 N m, not the +-50 N m range of
      rllab's released model that ours follows: a uniform random policy over +-3 N m gives
      -1915.8 (horizon 500) and -393.5 (horizon 100) against the paper's -1904.5 and -393.2;
      over +-50 N m it gives -1292.9 and -284.1 (the paper's code is not the released one:
      rllab's first public commit post-dates the paper, and its acrobot file keeps a
      commented-out +-3 torque control). The learners' numbers support the released +-50
      model (TRPO -315.7 +- 3.8 on it against the paper's -326.0 +- 24.4, -987.0 +- 98.5 on
      +-3), which the paper protocol runs.
    fixed_by: {max_torque: 3.0}   # runs on this variant (--tasks "ID?max_torque=3.0") lack it
    evidence: >-
      benchmarks/random_scale.py (results: benchmarks/results/duan2016/random_scale.md): 32 copies, 2 horizons, seed 0, actions uniform or Gaussian of
      scale 1, 2, 3, 5 or 50 N m with rescale_actions=False; Gaussian sigma 2 gives -1893.5 and
      -391.5. Our dynamics equal rllab's Box2D model run in the Box2D package (tests).
  - tasks: [rllab/CartPoleBalancing-v0, rllab/CartPoleBalancing-LS-v0,
            rllab/CartPoleBalancing-NO-v0, rllab/CartPoleBalancing-SI-v0]
    algos: [random]
    note: >-
      rllab's released reset writes the drawn angle and rates but leaves the bodies where they
      were built, which our default reproduces (reset_mode="rllab"); the paper's Random entries
      lie near our consistent reset instead (reset_mode="consistent"; with NO, on it), so the
      paper's code most likely reset consistently: a uniform random policy scores 64.0 / 75.0 (rllab / consistent) against the
      paper's 77.1 on Balancing, 62.4 / 74.4 against 77.1 with LS, 78.8 / 101.8 against 101.4
      with NO and 58.8 / 70.2 against 76.3 with SI.
    fixed_by: {reset_mode: consistent}   # the paper protocol runs this variant
    evidence: >-
      benchmarks/random_scale.py --tasks rllab/CartPoleBalancing-v0,rllab/CartPoleBalancing-LS-v0,
      rllab/CartPoleBalancing-NO-v0,rllab/CartPoleBalancing-SI-v0 --dists uniform --scales 10
      --reset-modes rllab,consistent (benchmarks/results/duan2016/random_scale.md).
  - tasks: [rllab/Swimmer-v0]
    algos: [random]
    kind: sign
    note: >-
      The printed Random 1.7 lost its minus sign: a random swimmer goes nowhere on average and
      pays 0.5 * 1e-2 * |a/scale|^2 per step, 2/3 * 0.005 on average for uniform actions, or
      -1.67 over 500 steps; ours is -1.7.
    evidence: >-
      policylab bench --suite all --algos random --protocol quick, in
      benchmarks/results/duan2016/random/: Swimmer random -1.7 over seeds 0-4.
