"""Per-sample outcome of an adaptation update (the control loop never sees an exception)."""

from __future__ import annotations

from enum import StrEnum


class SampleStatus(StrEnum):
    """What happened to one (zeta, rho) sample.

    ``ACCEPTED``: the learner state was updated. Every other value means the learner state is
    exactly as before the call.
    """

    ACCEPTED = "accepted"
    DISABLED = "disabled"  # kind = none: nothing is learned
    REJECTED_NONFINITE = "rejected_nonfinite"  # NaN/Inf in x, u or the residual
    REJECTED_SHAPE = "rejected_shape"  # wrong array shape
    REJECTED_OUTLIER = "rejected_outlier"  # |rho| > max_abs_residual (e.g. estimator reset)
    REJECTED_NUMERICS = "rejected_numerics"  # the update would have been ill-conditioned

    @property
    def accepted(self) -> bool:
        return self is SampleStatus.ACCEPTED
