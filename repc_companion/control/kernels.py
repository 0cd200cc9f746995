"""Which implementation of the tube's box bounds runs: the compiled kernel or numpy.

``repc_companion.control._tube_kernel`` (plain C, ``_tube_kernel.c``) does the per-cycle part
of the fast belief propagation and the box bounds (eqs. 3, 7, 8) in one call; the numpy code in
``tube.BeliefPropagator`` is the reference it is tested against. The extension is optional: it
is built by ``pip install`` when a C compiler is there; without it numpy runs.
``REPC_CONTROL_KERNELS=numpy`` in the environment forces the numpy implementation (read when a
``BeliefPropagator`` is built, i.e. per model version).
"""

from __future__ import annotations

import importlib
import os

API = 2  # the argument lists this module calls (TUBE_KERNEL_API in _tube_kernel.c)

try:
    compiled = importlib.import_module("repc_companion.control._tube_kernel")
except ImportError as exc:  # no compiler at install time: the numpy implementation runs
    compiled = None
    UNAVAILABLE_REASON = f"compiled tube kernel not built ({exc})"
else:
    UNAVAILABLE_REASON = ""
    if getattr(compiled, "API", None) != API:  # a stale build: rebuild with pip install
        UNAVAILABLE_REASON = (f"compiled tube kernel is stale (API {getattr(compiled, 'API', '?')}"
                              f", expected {API}; reinstall)")
        compiled = None

IMPLS = ("auto", "c", "numpy")
ENV_VAR = "REPC_CONTROL_KERNELS"


def why_not_compiled() -> str:
    """Empty when the compiled kernel would run for ``auto``, else the reason (one phrase)."""
    if compiled is None:
        return UNAVAILABLE_REASON
    if os.environ.get(ENV_VAR, "").strip().lower() == "numpy":
        return f"{ENV_VAR}=numpy"
    return ""


def resolve(impl: str = "auto") -> str:
    """``"c"`` or ``"numpy"`` for a requested ``impl`` in ``IMPLS``.

    ``auto``: the compiled kernel when it is built and not disabled by the environment;
    ``c`` raises ValueError when it is not available (tests and benchmarks that need it).
    """
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(IMPLS)}; got {impl!r}")
    if impl == "numpy":
        return "numpy"
    reason = why_not_compiled()
    if impl == "c" and reason:
        raise ValueError(f"impl='c' is not available: {reason}")
    return "numpy" if reason else "c"


def describe() -> str:
    """One phrase for benchmarks: what ``auto`` runs for the box bounds."""
    reason = why_not_compiled()
    return "c" if not reason else f"numpy ({reason})"
