"""Which attitude + thrust setpoint the control loop runs: compiled or Python (pure).

``repc_companion.vehicle._setpoint`` (plain C, ``_setpoint.c``) computes what
``attitude._thrust_vector_to_setpoint_py`` computes for the loop's case (a float64 ndarray of
shape (3,), ``params`` a ``VehicleParams`` and ``curve`` a ``ThrustCurve``), in one call: the
invalid-input fallback, the request shrink, limits 1-4, the body axes (both yaw
constructions), the quaternion (w >= 0), the curve's throttle and the "curve cannot produce
this thrust" branch, the tilt. The same operations in the same order and no FMA contraction
(the 2-norms are ``attitude._norm2``, the same on every CPython):
tests/vehicle/test_setpoint_native.py checks it against the Python reference bit for bit.
``attitude.thrust_vector_to_setpoint`` runs the Python reference for every other input and
when :data:`fast` is None.

The extension is optional (built by ``pip install`` / ``setup.py build_ext`` with a C
compiler) and guarded by an API number. ``REPC_VEHICLE_KERNELS=python`` (or ``numpy``, the
value the other packages' switches take) in the environment forces the Python reference; it
is read at import and by :func:`select` (not on every call: this is the 100 Hz path).
"""

from __future__ import annotations

import os
from collections.abc import Callable

from repc_companion.native import OptionalKernel

API = 2  # the argument list called here (SETPOINT_API in _setpoint.c)
ENV_VAR = "REPC_VEHICLE_KERNELS"
IMPLS = ("auto", "c", "python")
_FORCE_PYTHON = ("python", "numpy")

_KERNEL = OptionalKernel("repc_companion.vehicle._setpoint", ENV_VAR,
                         "compiled attitude setpoint", api=API)
#: The extension module (None when not built or stale).
compiled = _KERNEL.compiled
UNAVAILABLE_REASON = _KERNEL.unavailable_reason

#: ``fast(ux, uy, uz, yaw, zyx_yaw_exact, consts) -> tuple | None`` that
#: ``attitude.thrust_vector_to_setpoint`` calls (None: the Python reference runs).
fast: Callable[..., tuple | None] | None = None


def why_not_compiled() -> str:
    """Empty when ``auto`` runs the compiled setpoint, else the reason (one phrase)."""
    if compiled is None:
        return UNAVAILABLE_REASON
    value = os.environ.get(ENV_VAR, "").strip().lower()
    if value in _FORCE_PYTHON:
        return f"{ENV_VAR}={value}"
    return ""


def select(impl: str = "auto") -> str:
    """Choose what the loop's case runs (sets :data:`fast`); returns ``"c"`` or ``"python"``.
    ``auto``: compiled when built and not disabled by :data:`ENV_VAR`; ``c`` raises
    ValueError when it cannot run (tests and benchmarks that must measure it)."""
    global fast
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(IMPLS)}; got {impl!r}")
    if impl == "python":
        reason = "python"
    else:
        reason = why_not_compiled()
        if impl == "c" and reason:
            raise ValueError(f"impl='c' is not available: {reason}")
    fast = None if reason else compiled.setpoint
    return "python" if reason else "c"


def describe() -> str:
    """One phrase for benchmarks: what the loop's case runs now."""
    if fast is not None:
        return "c"
    reason = why_not_compiled()
    return f"python ({reason})" if reason else "python (selected)"


select()
