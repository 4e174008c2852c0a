"""Speed paths of the algorithms, apart from their readable definitions.

Each module here computes what an algorithm file defines with autograd (its loss, its update)
the same way, faster, and is held equal to that definition by a unit test. An algorithm file
reaches its fast path through one selection line (``from policylab.fast.<algo> import
choose_step``); the layering test (``tests/unit/test_architecture.py``) checks it.

Speed primitives that building blocks themselves use stay beside them, one layer down:
``nn/fastmlp.py`` (closed-form MLP passes and the NumPy MLP: acting and population evaluation
run it), ``nn/fisher.py``, ``nn/score.py`` and ``optim/fused.py`` (the fused Adam step;
``nn/qnets.py`` reads its state layout). ``fast/`` holds what is one algorithm's own: a loss's
closed-form gradient and the step built on it.
"""
