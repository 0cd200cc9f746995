"""Which implementation of the tube's box bounds runs: the compiled kernel or numpy.

``repc_companion.control._tube_kernel`` (plain C, ``_tube_kernel.c``) does the per-cycle part
of the fast belief propagation and the box bounds (eqs. 3, 7, 8) in one call; the numpy code in
``tube.BeliefPropagator`` is the reference it is tested against. The extension is optional: it
is built by ``pip install`` when a C compiler is there; without it numpy runs.
``REPC_CONTROL_KERNELS=numpy`` in the environment forces the numpy implementation (read when a
``BeliefPropagator`` is built, i.e. per model version).
"""

from __future__ import annotations

from repc_companion.native import IMPLS, OptionalKernel

API = 9  # the argument lists this module calls (TUBE_KERNEL_API in _tube_kernel.c)
ENV_VAR = "REPC_CONTROL_KERNELS"

_KERNEL = OptionalKernel("repc_companion.control._tube_kernel", ENV_VAR,
                         "compiled tube kernel", api=API)
compiled = _KERNEL.compiled
UNAVAILABLE_REASON = _KERNEL.unavailable_reason
why_not_compiled = _KERNEL.why_not_compiled
resolve = _KERNEL.resolve
__all__ = ["API", "ENV_VAR", "IMPLS", "UNAVAILABLE_REASON", "compiled", "describe", "resolve",
           "why_not_compiled"]


def describe() -> str:
    """One phrase for benchmarks: what ``auto`` runs for the box bounds."""
    reason = why_not_compiled()
    return "c" if not reason else f"numpy ({reason})"
