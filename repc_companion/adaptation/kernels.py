"""Which implementation of the learner step runs: the compiled kernel or the numpy reference.

``repc_companion.adaptation._kernels`` (plain C, ``_kernels.c``) does a whole ISSGPR or LWPR
update, and a whole prediction, in one call on the learner's own state arrays; the numpy code
in ``issgpr`` / ``lwpr`` is the reference it is tested against. The extension is optional: it
is built by ``pip install`` when a C compiler is there; without it every learner runs numpy.
``REPC_ADAPTATION_KERNELS=numpy`` in the environment forces the numpy implementation.
"""

from __future__ import annotations

import importlib
import logging
import mmap
import os

import numpy as np

from repc_companion.adaptation.status import SampleStatus

try:
    compiled = importlib.import_module("repc_companion.adaptation._kernels")
except ImportError as exc:  # no compiler at install time: the numpy implementation runs
    compiled = None
    UNAVAILABLE_REASON = f"compiled kernels not built ({exc})"
else:
    UNAVAILABLE_REASON = ""

IMPLS = ("auto", "c", "numpy")
ENV_VAR = "REPC_ADAPTATION_KERNELS"
# The order of the status codes the kernels return (0, 1, 2).
STATUSES = (SampleStatus.ACCEPTED, SampleStatus.REJECTED_NONFINITE,
            SampleStatus.REJECTED_NUMERICS)
_log = logging.getLogger(__name__)
_announced: set[str] = set()


def asarray_f64(x) -> np.ndarray:
    """The kernels' fallback for an argument that is not a contiguous float64 buffer."""
    return np.ascontiguousarray(x, dtype=float)


_HUGE_PAGE = 2 << 20  # bytes of a transparent huge page (x86-64, aarch64 with 4 kB pages)


def huge_page_zeros(n: int) -> np.ndarray:
    """Zeros (n,) float64 in an anonymous mapping advised ``MADV_HUGEPAGE`` (Linux).

    The ISSGPR kernel sweeps its whole packed Gram inverse (640 kB at D = 200) once per
    sample; right after the control loop's sleep that sweep pays a TLB miss per 4 kB page
    (measured on the 2-core dev VM: 75 us -> 61 us for one read of 640 kB with huge pages).
    Falls back to ``np.zeros`` where the advice is not available.
    """
    nbytes = 8 * n
    if not hasattr(mmap, "MADV_HUGEPAGE") or nbytes < _HUGE_PAGE // 4:
        return np.zeros(n)
    span = -(-nbytes // _HUGE_PAGE) * _HUGE_PAGE  # whole huge pages
    buf = mmap.mmap(-1, span + _HUGE_PAGE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    whole = np.frombuffer(buf, dtype=np.uint8)
    start = (-whole.ctypes.data) % _HUGE_PAGE  # first 2 MB boundary inside the mapping
    try:
        buf.madvise(mmap.MADV_HUGEPAGE)  # before the first touch: faults map huge pages
    except OSError:
        pass  # THP disabled: ordinary pages, same numbers
    return whole[start : start + nbytes].view(np.float64)


def resolve(impl: str, supported: bool = True) -> str:
    """``"c"`` or ``"numpy"`` for a requested ``impl`` in ``IMPLS``.

    ``auto``: the compiled kernel when it is built, ``supported`` by the configuration and not
    disabled by ``REPC_ADAPTATION_KERNELS=numpy``. ``c`` raises ValueError when that is not
    possible (tests and benchmarks that must measure it).
    """
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(IMPLS)}; got {impl!r}")
    if impl == "numpy":
        return "numpy"
    reason = why_not_compiled(supported)
    if impl == "c" and reason:
        raise ValueError(f"impl='c' is not available: {reason}")
    return "numpy" if reason else "c"


def why_not_compiled(supported: bool = True) -> str:
    """Empty when the compiled kernel would run for ``auto``, else the reason (one phrase)."""
    if compiled is None:
        return UNAVAILABLE_REASON
    if os.environ.get(ENV_VAR, "").strip().lower() == "numpy":
        return f"{ENV_VAR}=numpy"
    if not supported:
        return "no compiled kernel for this configuration"
    return ""


def announce(kind: str, impl: str, reason: str = "") -> None:
    """Log once per process and learner kind which implementation runs."""
    if kind in _announced:
        return
    _announced.add(kind)
    detail = "compiled C kernel" if impl == "c" else "numpy" + (f" ({reason})" if reason else "")
    _log.info("adaptation: %s learner step runs %s", kind, detail)
