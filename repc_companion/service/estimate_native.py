"""Which state estimate the control loop runs: compiled or Python (pure).

``repc_companion.service._estimate`` (plain C, ``_estimate.c``) computes what
``ControlCycle._estimate_py`` computes for the loop's case (a decoded ``codec.Odometry``
whose arrays are exact float64 ndarrays of the decoders' shapes, n = 6..9), in one call: x
(the lag model's thrust-acceleration states included, ``ControlCycle._thrust_acc``), whether
it is finite, the covariance (the template with the two 3 x 3 blocks, or all NaN), cov_ok and
the measurement noise V of ``link.measurement_noise`` with its ``_LAST_V`` cache (the same
read-only V object while the six variances repeat). The same operations in the same order
and no FMA contraction: tests/service/test_estimate_native.py checks it against the Python
reference bit for bit. ``ControlCycle._estimate`` runs the Python reference when :data:`fast`
is None or the kernel returns None (any other input).

The extension is optional (built by ``pip install`` / ``setup.py build_ext`` with a C
compiler) and guarded by an API number. ``REPC_SERVICE_KERNELS=python`` (or ``numpy``, the
value the other packages' switches take) in the environment forces the Python reference; it
is read at import and by :func:`select` (not on every call: this is the 100 Hz path).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from repc_companion.link import covariance, measurement_noise
from repc_companion.native import (
    FALLBACK_IMPLS,
    OptionalKernel,
    choose_compiled,
    describe_choice,
    fallback_reason,
)

API = 1  # the argument list called here (ESTIMATE_API in _estimate.c)
ENV_VAR = "REPC_SERVICE_KERNELS"
IMPLS = FALLBACK_IMPLS

_KERNEL = OptionalKernel("repc_companion.service._estimate", ENV_VAR,
                         "compiled state estimate", api=API)
#: The extension module (None when not built or stale).
compiled = _KERNEL.compiled
UNAVAILABLE_REASON = _KERNEL.unavailable_reason


def _usable_reference(self):
    return self.known and self.psd


def _info_class():
    """CovarianceInfo when its ``usable`` is ``self.known and self.psd`` (the kernel then
    reads the two slots), else None (the kernel calls ``usable``)."""
    cls = covariance.CovarianceInfo
    prop = vars(cls).get("usable")
    fget = getattr(prop, "fget", None)
    code, ref = getattr(fget, "__code__", None), _usable_reference.__code__
    if (type(prop) is not property or code is None or code.co_code != ref.co_code
            or code.co_names != ref.co_names):       # (co_consts: the docstring only)
        return None
    return cls


if compiled is not None:
    # x is a copy of one of these (n = 6..9), cov the template's: never written
    _X_PROTOS = tuple(np.zeros(n) for n in range(6, 10))
    compiled.configure(np.ndarray, _X_PROTOS, np.diag, np.nan, measurement_noise._LAST_V,
                       _info_class())

#: ``fast(odom, a_filt, template, n, mapping, sources) -> tuple | None`` that
#: ``ControlCycle._estimate`` calls (None: the Python reference runs).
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
    fast = compiled.estimate if on else None
    return "c" if on else "python"


def describe() -> str:
    """One phrase for benchmarks: what the loop's case runs now."""
    return describe_choice(fast is not None, why_not_compiled)


select()
