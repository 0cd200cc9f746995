"""Frozen, validated configuration of the online model adaptation (paper sect. 2.4).

Every dataclass validates itself in ``__post_init__`` and raises ``ValueError`` naming the field
and the offending value. Fields whose validity depends on the model (input dimension, state
indices) or on the control period are checked again by ``make_adaptation``.
The YAML layer (pydantic) maps one-to-one onto these classes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

KINDS = ("none", "observer", "lwpr", "issgpr")
MAPPINGS = ("input_disturbance", "residual")
GRAM_UPDATES = ("cholesky", "inverse")
FULL_POLICIES = ("replace_least_recent", "refuse")


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _positive(name: str, value: object) -> float:
    v = _number(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def _in_range(name: str, value: object, lo: float, hi: float, *, lo_open: bool, hi_open: bool):
    v = _number(name, value)
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if bad_lo or bad_hi:
        lb, rb = "(" if lo_open else "[", ")" if hi_open else "]"
        raise ValueError(f"{name} must be in {lb}{lo}, {hi}{rb}, got {value!r}")
    return v


def _count(name: str, value: object, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return value


def _choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    return value  # type: ignore[return-value]


def _length_scales(name: str, value: object) -> tuple[float, ...]:
    """Non-empty sequence of numbers > 0; ``inf`` allowed (the input is ignored)."""
    if not isinstance(value, tuple | list) or len(value) == 0:
        raise ValueError(f"{name} must be a non-empty sequence of numbers, got {value!r}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v) or v <= 0.0:
            raise ValueError(f"{name}[{i}] must be a number > 0 (inf allowed), got {v!r}")
        out.append(float(v))
    return tuple(out)


@dataclass(frozen=True)
class ObserverSettings:
    """L1-style Luenberger disturbance observer (paper sect. 2.4.3, Wang et al. 2013).

    Attributes
    ----------
    gain_per_s : float
        Adaptation gain Gamma (1/s). The discrete gain is ``g = gain_per_s * dt_s``; the
        observer error dynamics are stable for ``0 < g < 2 (1 + a)`` (see ``observer``), checked
        by ``make_adaptation``.
    predictor_time_constant_s : float
        Time constant of the state predictor's error feedback (the Hurwitz A_s of L1 control);
        discrete pole ``a = exp(-dt_s / tau)``. 0 gives a = 0 (no error feedback).
    """

    gain_per_s: float = 30.0
    predictor_time_constant_s: float = 0.02

    def __post_init__(self) -> None:
        _positive("observer.gain_per_s", self.gain_per_s)
        v = _number("observer.predictor_time_constant_s", self.predictor_time_constant_s)
        if v < 0.0:
            raise ValueError(f"observer.predictor_time_constant_s must be >= 0, got {v!r}")


@dataclass(frozen=True)
class LWPRSettings:
    """Locally Weighted Projection Regression (paper sect. 2.4.1, Vijayakumar et al. 2005).

    Attributes
    ----------
    length_scales : tuple of float, length d (learner input dimension)
        Receptive-field widths in the units of each input (quadrotor defaults: 0.4 m, 0.4 m/s,
        1.5 m/s^2 for p_ned, v_ned, u).
        Every field uses the fixed distance metric ``D = diag(1 / length_scales**2)``
        (no distance-metric adaptation). ``inf`` ignores an input.
    w_gen : float
        A new field is created at the sample when no field is activated above w_gen.
    forgetting : float
        Forgetting factor lambda of the incremental PLS statistics, in (0, 1].
    n_projections : int
        PLS projections per receptive field (the paper's local models use few).
    max_fields : int
        Cap on the number of receptive fields (memory bound).
    when_full : {"replace_least_recent", "refuse"}
        A sample that asks for a new field when the cap is reached either re-uses the field
        updated least recently (the learner keeps following the flight into new regions) or is
        learned only by the fields already there.
    max_updates_per_step : int
        At most this many (most activated) fields are updated per sample (time bound).
    max_predict_fields : int
        At most this many (most activated) fields enter a prediction (time bound).
    w_prune_min : float
        Fields activated below this weight are ignored for update and prediction.
    pls_ridge : float
        Regularizer added to each projection's SS when computing ``beta_r = SR/(SS + ridge)``
        and ``p_r`` (units of the scaled input squared times weight): keeps a young field from
        extrapolating a slope fitted on a few nearby samples.
    """

    length_scales: tuple[float, ...] = (0.4, 0.4, 0.4, 0.4, 0.4, 0.4, 1.5, 1.5, 1.5)
    w_gen: float = 0.2
    forgetting: float = 0.999
    n_projections: int = 2
    max_fields: int = 400
    when_full: str = "replace_least_recent"
    max_updates_per_step: int = 4
    max_predict_fields: int = 8
    w_prune_min: float = 1e-3
    pls_ridge: float = 1e-2

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "length_scales", _length_scales("lwpr.length_scales", self.length_scales)
        )
        _in_range("lwpr.w_gen", self.w_gen, 0.0, 1.0, lo_open=True, hi_open=True)
        _in_range("lwpr.forgetting", self.forgetting, 0.0, 1.0, lo_open=True, hi_open=False)
        _count("lwpr.n_projections", self.n_projections)
        _count("lwpr.max_fields", self.max_fields)
        _choice("lwpr.when_full", self.when_full, FULL_POLICIES)
        _count("lwpr.max_updates_per_step", self.max_updates_per_step)
        _count("lwpr.max_predict_fields", self.max_predict_fields)
        _in_range("lwpr.w_prune_min", self.w_prune_min, 0.0, self.w_gen, lo_open=False,
                  hi_open=True)
        _positive("lwpr.pls_ridge", self.pls_ridge)


@dataclass(frozen=True)
class ISSGPRSettings:
    """Incremental Sparse Spectrum GP regression (sect. 2.4.2, Gijsberts and Metta 2013).

    Attributes
    ----------
    n_frequencies : int
        D, the number of random frequencies (2 D sin/cos features).
    length_scales : tuple of float, length d
        Kernel length scales in input units: ``M = diag(1 / length_scales**2)``; frequencies
        are drawn from N(0, M). ``inf`` ignores an input.
    signal_std : float
        Kernel amplitude sigma (output units: state units per control period, e.g. m/s per
        step for a velocity residual): features are scaled by it.
    noise_std : float
        Observation noise sigma_n (output units); the ridge regularizer is ``sigma_n**2``.
    seed : int
        Seed of the frequency draw (the same seed gives the same features).
    gram_update : {"inverse", "cholesky"}
        ``cholesky``: rank-1 update of the Cholesky factor of the regularized Gram matrix
        (Gijsberts and Metta; LAPACK tpqrt). ``inverse``: Sherman-Morrison update of its
        inverse (BLAS symv/syr). Both are O(D^2) per sample and equal batch ridge regression
        to 1e-8 (tests, also after 10^5 samples). Default ``inverse``: at D = 200 a learner
        step (update + predict) measured ~60 us tight on the 2-core dev VM against ~400 us with
        the factor update (LAPACK tpqrt overhead per column); ``cholesky`` is the numerically
        more robust form.
    """

    n_frequencies: int = 200
    length_scales: tuple[float, ...] = (2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0)
    signal_std: float = 0.05
    noise_std: float = 0.02
    seed: int = 0
    gram_update: str = "inverse"

    def __post_init__(self) -> None:
        _count("issgpr.n_frequencies", self.n_frequencies)
        object.__setattr__(
            self, "length_scales", _length_scales("issgpr.length_scales", self.length_scales)
        )
        _positive("issgpr.signal_std", self.signal_std)
        _positive("issgpr.noise_std", self.noise_std)
        _count("issgpr.seed", self.seed, minimum=0)
        _choice("issgpr.gram_update", self.gram_update, GRAM_UPDATES)


@dataclass(frozen=True)
class AdaptationSettings:
    """Which learner runs, what it learns, and how its output reaches the controller.

    Attributes
    ----------
    kind : {"none", "observer", "lwpr", "issgpr"}
    lowpass_cutoff_hz : float
        Cutoff of the first-order low-pass filter on the learner output (paper sect. 2.4:
        tuned to the closed loop's response time). Must be below the Nyquist rate.
    learned_outputs : tuple of int
        State indices whose residual is learned (element-wise outputs); for the quadrotor the
        velocity components (3, 4, 5).
    mapping : {"input_disturbance", "residual"}
        ``input_disturbance``: the learned residual is explained by an input-like disturbance
        d (least squares on the learned rows of E_d, see ``disturbance``), rho^ = E_d d and
        u_c = -d (``ModelCorrection.from_input_disturbance``). ``residual``: rho^ is the
        learned residual on its rows and zero elsewhere, u_c its least-squares input
        (``ModelCorrection.from_residual``).
    max_abs_residual : float
        Residual components (state units per control period) beyond this are absurd (e.g. after
        an estimator reset): the sample is rejected. Learner outputs are clipped to it too.
    observer, lwpr, issgpr : the learners' own settings (only the selected one is used).
    """

    kind: str = "none"
    lowpass_cutoff_hz: float = 2.0
    learned_outputs: tuple[int, ...] = (3, 4, 5)
    mapping: str = "input_disturbance"
    max_abs_residual: float = 0.5
    observer: ObserverSettings = field(default_factory=ObserverSettings)
    lwpr: LWPRSettings = field(default_factory=LWPRSettings)
    issgpr: ISSGPRSettings = field(default_factory=ISSGPRSettings)

    def __post_init__(self) -> None:
        _choice("adaptation.kind", self.kind, KINDS)
        _positive("adaptation.lowpass_cutoff_hz", self.lowpass_cutoff_hz)
        outs = self.learned_outputs
        if not isinstance(outs, tuple | list) or len(outs) == 0:
            raise ValueError(
                f"adaptation.learned_outputs must be a non-empty sequence, got {outs!r}"
            )
        for i, j in enumerate(outs):
            _count(f"adaptation.learned_outputs[{i}]", j, minimum=0)
        if len(set(outs)) != len(outs):
            raise ValueError(f"adaptation.learned_outputs has duplicates: {outs!r}")
        object.__setattr__(self, "learned_outputs", tuple(outs))
        _choice("adaptation.mapping", self.mapping, MAPPINGS)
        _positive("adaptation.max_abs_residual", self.max_abs_residual)
        for name, cls in (("observer", ObserverSettings), ("lwpr", LWPRSettings),
                          ("issgpr", ISSGPRSettings)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"adaptation.{name} must be a {cls.__name__}, "
                                 f"got {getattr(self, name)!r}")
