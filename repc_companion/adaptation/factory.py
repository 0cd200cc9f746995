"""``make_adaptation``: settings + model + period -> the object the daemon calls per cycle."""

from __future__ import annotations

import numpy as np

from repc_companion.adaptation.disturbance import disturbance_matrix
from repc_companion.adaptation.issgpr import ISSGPR
from repc_companion.adaptation.learner import Learner
from repc_companion.adaptation.lwpr import LWPR
from repc_companion.adaptation.observer import LuenbergerObserver
from repc_companion.adaptation.pipeline import Adaptation, Predictor
from repc_companion.adaptation.settings import AdaptationSettings
from repc_companion.control.discretize import Discretizer


def make_learner(settings: AdaptationSettings, n_inputs: int, dt_s: float) -> Learner | None:
    """The learner selected by ``settings.kind`` (None for ``none``)."""
    p = len(settings.learned_outputs)
    if settings.kind == "observer":
        return LuenbergerObserver(settings.observer, n_inputs, p, dt_s)
    if settings.kind == "lwpr":
        return LWPR(settings.lwpr, n_inputs, p)
    if settings.kind == "issgpr":
        return ISSGPR(settings.issgpr, n_inputs, p)
    return None


def make_adaptation(settings: AdaptationSettings, model, dt_s: float, *,
                    predictor: Predictor | None = None,
                    e_d: np.ndarray | None = None) -> Adaptation:
    """Build the per-cycle adaptation for ``model`` (a ``DynamicsModel``) at period ``dt_s``.

    By default the nominal prediction x~ comes from ``Discretizer`` (exact ZOH for linear
    models, RK4 otherwise) and the disturbance matrix E_d from ``disturbance_matrix`` (linear
    models; it equals B_d unless the input acts through actuator dynamics), else the discrete
    B about the nominal point at x = 0. ``predictor`` / ``e_d`` override them (tests, or a
    controller that already owns a discretizer); with both given, ``model`` may be None and
    (n, m) is taken from ``e_d``. Raises ValueError naming the bad field.
    """
    if not isinstance(settings, AdaptationSettings):
        raise ValueError(f"settings must be an AdaptationSettings, got {settings!r}")
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    if predictor is None or e_d is None:
        disc = Discretizer(model, dt_s)
        if predictor is None:
            predictor = disc.predict
        if e_d is None:
            e_d = disturbance_matrix(model, settings.learned_outputs, dt_s)
        if e_d is None:
            x_lin = np.zeros(model.n)
            e_d = disc.linearize(x_lin, np.asarray(model.nominal_input(x_lin), float)).B
    e_d = np.asarray(e_d, dtype=float)
    if e_d.ndim != 2:
        raise ValueError(f"e_d must be an (n, m) matrix, got shape {e_d.shape}")
    learner = make_learner(settings, e_d.shape[0] + e_d.shape[1], dt_s)
    return Adaptation(settings, learner, predictor, e_d, dt_s)
