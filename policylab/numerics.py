"""Same numbers on any machine of our kind: pin the CPU math libraries' code paths.

A float32 result depends on the order of its additions, and the math libraries under PyTorch
and NumPy choose that order at run time from the CPU they find and from where the data lies:

- **MKL** (PyTorch's BLAS on x86) picks a kernel per instruction set and vendor (an AMD EPYC and
  an Intel Xeon take different ``sgemm`` paths), and for small matrices also per memory alignment:
  the same 3 × 64 product gave different last bits for parameters at 8 mod 64 bytes and at 64.
  Its *conditional numerical reproducibility* mode ``MKL_CBWR=COMPATIBLE,STRICT`` runs the one
  code path Intel guarantees to give the same results on every Intel and compatible (AMD) CPU,
  independently of alignment (``STRICT``). Intel's ``AVX2`` branch is not an option: on a non-Intel
  CPU MKL silently falls back to its ``AUTO`` branch (measured here: ``mkl_cbwr_get`` answers 2).
- **ATen**'s own vectorized kernels (reductions, ``tanh``, ``exp``…) dispatch on the widest
  instruction set: ``ATEN_CPU_CAPABILITY=avx2`` keeps an AVX-512 machine on the AVX2 kernels
  every machine of our kind has.
- **oneDNN** (convolutions): ``ONEDNN_MAX_CPU_ISA=AVX2`` likewise.
- **OpenBLAS** (NumPy's BLAS, used by the NumPy acting paths): ``OPENBLAS_CORETYPE=Haswell``, its
  AVX2 kernels. It is read when NumPy loads, so it only takes effect if policylab is imported
  before NumPy (the ``policylab`` command always is) or the variable is set in the shell.
- **NumPy**'s own SIMD loops (``tanh``, ``exp``, ``log``… on the NumPy acting and closed-form
  gradient paths) dispatch at import to AVX-512 variants where the CPU has them, with their own
  polynomials and tables: ``NPY_DISABLE_CPU_FEATURES`` naming the AVX-512 targets keeps them on
  the AVX2 loops. Read when NumPy loads, like ``OPENBLAS_CORETYPE``.

MKL reads ``MKL_CBWR`` at its first call and ATen its capability at its first dispatch, so setting
them at ``import policylab`` works even after ``import torch``, as long as no tensor math ran
before. :func:`configure` does this (``os.environ.setdefault``: a value in the environment wins);
:func:`status` reports what is in force. ``POLICYLAB_NUMERICS=native`` leaves every library at its
own default: faster products (MKL's compatible path costs ~2–3× on a product, from a 64-64
layer to a 50,000 × 100 × 50 one and DDPG's 32 × 400 × 300; 1.2–1.5× on whole training runs —
docs/reproducibility.md), but the last bits, and so trained agents, then depend on the CPU.
NumPy's OpenBLAS, pinned to its Haswell kernels, keeps full speed and the same bits on every AVX2
machine, so the speed paths for large products use it.
"""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path
from typing import Any

MODE_VAR = "POLICYLAB_NUMERICS"
MODES = ("reproducible", "native")
MKL_SETTING = "COMPATIBLE,STRICT"
# NumPy 2's dispatch targets (X86_V4, AVX512_ICL/SPR) and NumPy 1's; unknown names are ignored
NUMPY_AVX512 = ("X86_V4 AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL "
                "AVX512_ICL AVX512_SPR")
_READ_AT_NUMPY_IMPORT = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")
_MKL_COMPATIBLE, _MKL_STRICT = 3, 0x10000  # mkl_cbwr.h: MKL_CBWR_COMPATIBLE, MKL_CBWR_STRICT


def _cpu_has_avx2() -> bool:
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return False
    return " avx2" in text


def settings() -> dict[str, str]:
    """The environment variables the ``reproducible`` mode sets on this machine (none off x86 or
    on a CPU without AVX2, where these libraries have one code path or no AVX2 kernels)."""
    out = {"MKL_CBWR": MKL_SETTING}
    if _cpu_has_avx2():
        out.update(ATEN_CPU_CAPABILITY="avx2", ONEDNN_MAX_CPU_ISA="AVX2",
                   OPENBLAS_CORETYPE="Haswell", NPY_DISABLE_CPU_FEATURES=NUMPY_AVX512)
    return out


def mode() -> str:
    """``reproducible`` (the default) or ``native``, from ``POLICYLAB_NUMERICS``."""
    value = os.environ.get(MODE_VAR, "reproducible").strip().lower() or "reproducible"
    return value if value in MODES else "reproducible"


def configure() -> None:
    """Set :func:`settings` as environment defaults, unless ``POLICYLAB_NUMERICS=native``.

    Called on ``import policylab``; cheap, imports nothing. Child processes (sweep workers, Ray
    workers) inherit the variables.
    """
    if mode() == "native":
        return
    for key, value in settings().items():
        if key in _READ_AT_NUMPY_IMPORT and "numpy" in sys.modules:
            continue  # too late for this process; setting it would only mislead children's reports
        os.environ.setdefault(key, value)


def mkl_branch() -> int | None:
    """MKL's code-branch setting in force (``mkl_cbwr_get(MKL_CBWR_ALL)``), or None where torch is
    not loaded or carries no MKL. 65539 = COMPATIBLE | STRICT."""
    torch = sys.modules.get("torch")
    if torch is None:
        return None
    lib_path = Path(torch.__file__).parent / "lib" / "libtorch_cpu.so"
    try:
        lib = ctypes.CDLL(str(lib_path))
        get = lib.mkl_serv_cbwr_get
    except (OSError, AttributeError):
        return None
    get.argtypes, get.restype = [ctypes.c_int], ctypes.c_int
    return int(get(~0))


def numpy_avx512_in_use() -> bool | None:
    """Whether NumPy's loops may dispatch to AVX-512 in this process (None: NumPy not loaded or
    its feature table not found)."""
    if "numpy" not in sys.modules:
        return None
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # NumPy 1
        try:
            from numpy.core._multiarray_umath import __cpu_features__ as features
        except ImportError:
            return None
    return any(on for name, on in features.items() if name.startswith("AVX512") or name == "X86_V4")


def status() -> dict[str, Any]:
    """What is in force: the mode, each library's setting, and whether MKL took it."""
    branch = mkl_branch()
    out: dict[str, Any] = {"mode": mode(), **{k: os.environ.get(k) for k in settings()}}
    out["mkl_branch"] = branch
    out["mkl_reproducible"] = (None if branch is None
                               else branch == (_MKL_COMPATIBLE | _MKL_STRICT))
    numpy = sys.modules.get("numpy")
    if numpy is not None:
        out["numpy_avx512"] = numpy_avx512_in_use()
    torch = sys.modules.get("torch")
    if torch is not None:
        out["aten_capability"] = torch.backends.cpu.get_cpu_capability()
        out["torch_threads"] = torch.get_num_threads()
    return out
