"""``make_adaptation``: settings + model + period -> the object the daemon calls per cycle."""

from __future__ import annotations

import numpy as np

from repc_companion.adaptation.issgpr import ISSGPR
from repc_companion.adaptation.learner import Learner
from repc_companion.adaptation.lwpr import LWPR
from repc_companion.adaptation.observer import LuenbergerObserver
from repc_companion.adaptation.pipeline import Adaptation, Predictor
from repc_companion.adaptation.settings import AdaptationSettings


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
                    b_d: np.ndarray | None = None) -> Adaptation:
    """Build the per-cycle adaptation for ``model`` (a ``DynamicsModel``) at period ``dt_s``.

    By default the nominal prediction x~ and the discrete input matrix B come from
    ``repc_companion.control.discretize`` (exact ZOH for linear models, RK4 otherwise; B at the
    model's nominal point about x = 0). ``predictor`` / ``b_d`` override them (tests, or a
    controller that already owns a discretizer); with both given, ``model`` may be None and
    (n, m) is taken from ``b_d``. Raises ValueError naming the bad field.
    """
    if not isinstance(settings, AdaptationSettings):
        raise ValueError(f"settings must be an AdaptationSettings, got {settings!r}")
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    if predictor is None or b_d is None:
        from repc_companion.control.discretize import Discretizer

        disc = Discretizer(model, dt_s)
        if predictor is None:
            predictor = disc.predict
        if b_d is None:
            x_lin = np.zeros(model.n)
            b_d = disc.linearize(x_lin, np.asarray(model.nominal_input(x_lin), float)).B
    b_d = np.asarray(b_d, dtype=float)
    if b_d.ndim != 2:
        raise ValueError(f"b_d must be an (n, m) matrix, got shape {b_d.shape}")
    learner = make_learner(settings, b_d.shape[0] + b_d.shape[1], dt_s)
    return Adaptation(settings, learner, predictor, b_d, dt_s)
