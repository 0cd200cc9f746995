"""Online model adaptation (paper sect. 2.4): observer, LWPR, ISSGPR and the output filter.

Pure numpy/scipy. Each cycle the learner consumes zeta_{k-1} = (x_{k-1}, u_{k-1}) and the
residual rho_k = x_k - x~_k of the learned state rows (x~_k: nominal discrete prediction),
predicts rho^ at (x_k, u_{k-1}), and the low-pass-filtered estimate becomes the controller's
``ModelCorrection`` (rho^ added to c~ in eq. 2, u_c in eq. 11)::

    adapt = make_adaptation(AdaptationSettings(kind="lwpr"), model, dt_s)
    corr = adapt.correction(x_k, u_prev)              # ModelCorrection, always finite
    result = ctrl.step(Estimate(x_k, cov), reference, corr)
    status = adapt.observe(x_k, u_prev, x_prev)       # SampleStatus, never raises
    adapt.reset(clear=False)                          # after an estimator reset

Modules: ``settings`` (frozen, validated configuration), ``pipeline`` (the per-cycle object),
``factory`` (``make_adaptation``), ``observer`` (L1-style Luenberger observer), ``lwpr``,
``issgpr`` + ``gram`` (recursive ridge regression), ``lowpass``, ``status``, ``learner``
(the interface every learner implements).
"""

from repc_companion.adaptation.factory import make_adaptation, make_learner
from repc_companion.adaptation.issgpr import ISSGPR
from repc_companion.adaptation.lowpass import LowPassFilter
from repc_companion.adaptation.lwpr import LWPR
from repc_companion.adaptation.observer import LuenbergerObserver
from repc_companion.adaptation.pipeline import Adaptation
from repc_companion.adaptation.settings import (
    AdaptationSettings,
    ISSGPRSettings,
    LWPRSettings,
    ObserverSettings,
)
from repc_companion.adaptation.status import SampleStatus

__all__ = [
    "ISSGPR",
    "LWPR",
    "Adaptation",
    "AdaptationSettings",
    "ISSGPRSettings",
    "LWPRSettings",
    "LowPassFilter",
    "LuenbergerObserver",
    "ObserverSettings",
    "SampleStatus",
    "make_adaptation",
    "make_learner",
]
