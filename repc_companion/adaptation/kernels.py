"""Which implementation of the learner step runs: the compiled kernel or the numpy reference.

``repc_companion.adaptation._kernels`` (plain C, ``_kernels.c``) does a whole ISSGPR or LWPR
update, and a whole prediction, in one call on the learner's own state arrays; the numpy code
in ``issgpr`` / ``lwpr`` is the reference it is tested against. The extension is optional: it
is built by ``pip install`` when a C compiler is there; without it every learner runs numpy.
``REPC_ADAPTATION_KERNELS=numpy`` in the environment forces the numpy implementation.
"""

from __future__ import annotations

import logging
import mmap

import numpy as np

from repc_companion.adaptation.status import SampleStatus
from repc_companion.native import IMPLS, OptionalKernel

ENV_VAR = "REPC_ADAPTATION_KERNELS"
_KERNEL = OptionalKernel("repc_companion.adaptation._kernels", ENV_VAR, "compiled kernels")
compiled = _KERNEL.compiled
UNAVAILABLE_REASON = _KERNEL.unavailable_reason
why_not_compiled = _KERNEL.why_not_compiled
resolve = _KERNEL.resolve
__all__ = ["ENV_VAR", "IMPLS", "STATUSES", "UNAVAILABLE_REASON", "announce", "asarray_f64",
           "compiled", "huge_page_zeros", "resolve", "why_not_compiled"]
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


def announce(kind: str, impl: str, reason: str = "") -> None:
    """Log once per process and learner kind which implementation runs."""
    if kind in _announced:
        return
    _announced.add(kind)
    detail = "compiled C kernel" if impl == "c" else "numpy" + (f" ({reason})" if reason else "")
    _log.info("adaptation: %s learner step runs %s", kind, detail)
