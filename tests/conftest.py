"""Shared test settings: one PyTorch and BLAS thread (fast for small problems, deterministic)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy loads: small solves, no pool

# isort: off
# policylab first: it pins the math libraries' code paths before NumPy and torch load them, as
# the `policylab` command does (policylab/numerics.py)
import policylab  # noqa: E402, F401
import matplotlib  # noqa: E402
import torch  # noqa: E402
# isort: on

matplotlib.use("Agg")
torch.set_num_threads(1)
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray with 2 CPUs for a test module (each start costs seconds); skips the module
    where Ray is not installed."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, object_store_memory=80 * 1024**2, include_dashboard=False,
             log_to_driver=False)
    yield ray
    ray.shutdown()
