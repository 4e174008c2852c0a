# Env steps per CPU-second of one run on one core, by protocol (its samples per iteration decide
# how many env copies step together). `policylab bench --dry-run` uses these where the store has
# no finished runs of the same algorithm, task and batch size to measure from; a task missing
# here is estimated from env_steps_per_second (at the end of this file).
#
# Measured 2026-12-15 on a shared 2-core machine (load average 9-12 from other jobs), pinned to
# one core, as process CPU time (wall time was about 4x longer under that load): pl.train with the
# protocol's config on the rllab task's native vectorized env (CEM: after make_vec learned to
# build it; the other rows agree within the noise either way).
steps_per_second:
  quick:                                  # 2,500 steps per iteration = 5 copies x 500
    random: {rllab/CartPoleBalancing-v0: 22594, rllab/DoubleInvertedPendulum-v0: 21404, rllab/AcrobotSwingUp-v0: 6027}
    reinforce: {rllab/CartPoleBalancing-v0: 5293}
    tnpg: {rllab/CartPoleBalancing-v0: 9484}
    rwr: {rllab/CartPoleBalancing-v0: 4379}
    reps: {rllab/CartPoleBalancing-v0: 5473}
    trpo: {rllab/CartPoleBalancing-v0: 10931, rllab/DoubleInvertedPendulum-v0: 10512, rllab/AcrobotSwingUp-v0: 4170}
    cem: {rllab/CartPoleBalancing-v0: 12649}
    cmaes: {rllab/CartPoleBalancing-v0: 6404}
    ddpg: {rllab/CartPoleBalancing-v0: 345}
  paper:                                  # 50,000 steps per iteration = 100 copies x 500; benchmarks/paper_costs.py, 2026-12-22
    # CPU time pinned to one core, load average 3 when written; cem, cmaes: a run's floor (full-length episodes; cmaes: the lazy eigendecompositions spread over their gap); ddpg: the steps that update
    random: {rllab/AcrobotSwingUp-v0: 1634775, rllab/CartPoleBalancing-v0: 1035785, rllab/CartPoleSwingUp-v0: 1126426, rllab/DoubleInvertedPendulum-v0: 32064, rllab/MountainCar-v0: 181105}
    reinforce: {rllab/AcrobotSwingUp-v0: 120462, rllab/CartPoleBalancing-v0: 119269, rllab/CartPoleSwingUp-v0: 120543, rllab/DoubleInvertedPendulum-v0: 24945, rllab/MountainCar-v0: 69187}
    tnpg: {rllab/AcrobotSwingUp-v0: 57421, rllab/CartPoleBalancing-v0: 50966, rllab/CartPoleSwingUp-v0: 63228, rllab/DoubleInvertedPendulum-v0: 18194, rllab/MountainCar-v0: 41391}
    rwr: {rllab/AcrobotSwingUp-v0: 23156, rllab/CartPoleBalancing-v0: 18950, rllab/CartPoleSwingUp-v0: 22540, rllab/DoubleInvertedPendulum-v0: 12720, rllab/MountainCar-v0: 35460}
    reps: {rllab/AcrobotSwingUp-v0: 11349, rllab/CartPoleBalancing-v0: 9671, rllab/CartPoleSwingUp-v0: 11173, rllab/DoubleInvertedPendulum-v0: 7989, rllab/MountainCar-v0: 40094}
    trpo: {rllab/AcrobotSwingUp-v0: 59945, rllab/CartPoleBalancing-v0: 65358, rllab/CartPoleSwingUp-v0: 48506, rllab/DoubleInvertedPendulum-v0: 16409, rllab/MountainCar-v0: 36127}
    cem: {rllab/AcrobotSwingUp-v0: 352901, rllab/CartPoleBalancing-v0: 304933, rllab/CartPoleSwingUp-v0: 252166, rllab/DoubleInvertedPendulum-v0: 22573, rllab/MountainCar-v0: 126843}
    cmaes: {rllab/AcrobotSwingUp-v0: 15534, rllab/CartPoleBalancing-v0: 14777, rllab/CartPoleSwingUp-v0: 14626, rllab/DoubleInvertedPendulum-v0: 8201, rllab/MountainCar-v0: 15680}
    ddpg: {rllab/CartPoleBalancing-v0: 425}

# Env steps per CPU second of each task alone, uniform random actions at the protocol's copies
# per step (benchmarks/env_speeds.py, one core, 2026-12-15, same loaded machine, Numba kernels
# on). `--dry-run` uses them for an algorithm listed above on another task: its own cost per step
# (listed time per step minus that task's env time) plus the target task's env time. The
# policy's cost still grows with the observation size, so such estimates are lower bounds.
env_steps_per_second:
  quick:
    rllab/CartPoleBalancing-v0: 236390  # 5 copies
    rllab/CartPoleSwingUp-v0: 318498  # 5 copies
    rllab/MountainCar-v0: 139313  # 5 copies (native contact kernel, exact culls; was 119,795 before them in the same run, 37,431 on Box2D)
    rllab/AcrobotSwingUp-v0: 302690  # 5 copies (vectorized kernel; was 291,771)
    rllab/DoubleInvertedPendulum-v0: 30469  # 5 copies
    rllab/Swimmer-v0: 7763  # 5 copies
    rllab/Hopper-v0: 23427  # 5 copies
    rllab/Walker2d-v0: 56643  # 5 copies
    rllab/HalfCheetah-v0: 66076  # 5 copies
    rllab/Ant-v0: 16324  # 5 copies
    rllab/SimpleHumanoid-v0: 16367  # 5 copies
    rllab/Humanoid-v0: 4033  # 5 copies
    rllab/CartPoleBalancing-LS-v0: 860653  # 25 copies
    rllab/CartPoleSwingUp-LS-v0: 1136164  # 25 copies
    rllab/MountainCar-LS-v0: 242068  # 25 copies
    rllab/AcrobotSwingUp-LS-v0: 1121029  # 25 copies (vectorized kernel; was 822,190)
    rllab/DoubleInvertedPendulum-LS-v0: 44148  # 25 copies
    rllab/CartPoleBalancing-NO-v0: 416101  # 25 copies
    rllab/CartPoleSwingUp-NO-v0: 617785  # 25 copies
    rllab/MountainCar-NO-v0: 231126  # 25 copies
    rllab/AcrobotSwingUp-NO-v0: 697361  # 25 copies (vectorized kernel; was 498,196)
    rllab/DoubleInvertedPendulum-NO-v0: 38533  # 25 copies
    rllab/CartPoleBalancing-SI-v0: 858553  # 25 copies
    rllab/CartPoleSwingUp-SI-v0: 1117666  # 25 copies
    rllab/MountainCar-SI-v0: 238228  # 25 copies
    rllab/AcrobotSwingUp-SI-v0: 991593  # 25 copies (vectorized kernel; was 741,809)
    rllab/DoubleInvertedPendulum-SI-v0: 42368  # 25 copies
    rllab/SwimmerGather-v0: 6837  # 5 copies
    rllab/AntGather-v0: 9519  # 5 copies
    rllab/SwimmerMaze-v0: 4766  # 5 copies
    rllab/AntMaze-v0: 9467  # 5 copies
  paper:
    rllab/CartPoleBalancing-v0: 2639760  # 100 copies
    rllab/CartPoleSwingUp-v0: 2701339  # 100 copies
    rllab/MountainCar-v0: 328318  # 100 copies (native contact kernel, exact culls; was 256,828 before them in the same run, 44,123 on Box2D)
    rllab/AcrobotSwingUp-v0: 2648755  # 100 copies (vectorized kernel; was 1,343,738)
    rllab/DoubleInvertedPendulum-v0: 45480  # 100 copies
    rllab/Swimmer-v0: 8183  # 100 copies
    rllab/Hopper-v0: 36384  # 100 copies
    rllab/Walker2d-v0: 91686  # 100 copies
    rllab/HalfCheetah-v0: 106948  # 100 copies
    rllab/Ant-v0: 17630  # 100 copies
    rllab/SimpleHumanoid-v0: 19263  # 100 copies
    rllab/Humanoid-v0: 4377  # 100 copies
    rllab/CartPoleBalancing-LS-v0: 5954902  # 500 copies
    rllab/CartPoleSwingUp-LS-v0: 5349674  # 500 copies
    rllab/MountainCar-LS-v0: 312612  # 500 copies
    rllab/AcrobotSwingUp-LS-v0: 3788282  # 500 copies (vectorized kernel; was 1,456,718)
    rllab/DoubleInvertedPendulum-LS-v0: 42319  # 500 copies
    rllab/CartPoleBalancing-NO-v0: 1622825  # 500 copies
    rllab/CartPoleSwingUp-NO-v0: 2881373  # 500 copies
    rllab/MountainCar-NO-v0: 314269  # 500 copies
    rllab/AcrobotSwingUp-NO-v0: 2581051  # 500 copies (vectorized kernel; was 1,364,537)
    rllab/DoubleInvertedPendulum-NO-v0: 39619  # 500 copies
    rllab/CartPoleBalancing-SI-v0: 6043916  # 500 copies
    rllab/CartPoleSwingUp-SI-v0: 4958367  # 500 copies
    rllab/MountainCar-SI-v0: 299310  # 500 copies
    rllab/AcrobotSwingUp-SI-v0: 2672073  # 500 copies (vectorized kernel; was 1,398,130)
    rllab/DoubleInvertedPendulum-SI-v0: 44991  # 500 copies
    rllab/SwimmerGather-v0: 7898  # 100 copies
    rllab/AntGather-v0: 14027  # 100 copies
    rllab/SwimmerMaze-v0: 5554  # 100 copies
    rllab/AntMaze-v0: 11981  # 100 copies
