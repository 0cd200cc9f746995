"""Online model adaptation (paper sect. 2.4): observer, LWPR, ISSGPR and the output filter.

Pure numpy/scipy. The daemon builds one object with ``make_adaptation`` and calls
``observe`` / ``correction`` once per cycle (see ``pipeline``).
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
