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

from collections.abc import Callable

from repc_companion.native import (
    FALLBACK_IMPLS,
    OptionalKernel,
    choose_compiled,
    describe_choice,
    fallback_reason,
)

API = 2  # the argument list called here (SETPOINT_API in _setpoint.c)
ENV_VAR = "REPC_VEHICLE_KERNELS"
IMPLS = FALLBACK_IMPLS

_KERNEL = OptionalKernel("repc_companion.vehicle._setpoint", ENV_VAR,
                         "compiled attitude setpoint", api=API)
#: The extension module (None when not built or stale).
compiled = _KERNEL.compiled
UNAVAILABLE_REASON = _KERNEL.unavailable_reason

#: ``fast(ux, uy, uz, yaw, zyx_yaw_exact, consts) -> tuple | None`` that
#: ``attitude.thrust_vector_to_setpoint`` calls (None: the Python reference runs).
fast: Callable[..., tuple | None] | None = None


def why_not_compiled() -> str:
    """Empty when ``auto`` runs the compiled module, else the reason (one phrase)."""
    return fallback_reason(compiled, UNAVAILABLE_REASON, ENV_VAR)


def select(impl: str = "auto") -> str:
    """Choose what the loop's case runs (sets :data:`fast`); returns ``"c"`` or ``"python"``.
    ``auto``: compiled when built and not disabled by :data:`ENV_VAR`; ``c`` raises
    ValueError when it cannot run (tests and benchmarks that must measure it)."""
    global fast
    on = choose_compiled(impl, why_not_compiled)
    fast = compiled.setpoint if on else None
    return "c" if on else "python"


def describe() -> str:
    """One phrase for benchmarks: what the loop's case runs now."""
    return describe_choice(fast is not None, why_not_compiled)


select()
