"""Configuration errors name the field and the value; the factory checks model-dependent ones."""

from __future__ import annotations

import dataclasses

import pytest

from repc_companion.adaptation import (
    ISSGPR,
    LWPR,
    AdaptationSettings,
    ISSGPRSettings,
    LuenbergerObserver,
    LWPRSettings,
    ObserverSettings,
    make_adaptation,
)
from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslational

DT_S = 0.01


@pytest.mark.parametrize(
    "cls, field, value, match",
    [
        (AdaptationSettings, "kind", "kalman", "adaptation.kind"),
        (AdaptationSettings, "lowpass_cutoff_hz", 0.0, "adaptation.lowpass_cutoff_hz"),
        (AdaptationSettings, "lowpass_cutoff_hz", float("nan"), "adaptation.lowpass_cutoff_hz"),
        (AdaptationSettings, "learned_outputs", (), "adaptation.learned_outputs"),
        (AdaptationSettings, "learned_outputs", (3, 3), "adaptation.learned_outputs"),
        (AdaptationSettings, "learned_outputs", (3, -1), r"adaptation.learned_outputs\[1\]"),
        (AdaptationSettings, "mapping", "both", "adaptation.mapping"),
        (AdaptationSettings, "max_abs_residual", -1.0, "adaptation.max_abs_residual"),
        (AdaptationSettings, "lwpr", {"w_gen": 0.1}, "adaptation.lwpr"),
        (ObserverSettings, "gain_per_s", 0.0, "observer.gain_per_s"),
        (ObserverSettings, "predictor_time_constant_s", -0.1,
         "observer.predictor_time_constant_s"),
        (LWPRSettings, "length_scales", (1.0, 0.0), r"lwpr.length_scales\[1\]"),
        (LWPRSettings, "length_scales", (1.0, float("nan")), r"lwpr.length_scales\[1\]"),
        (LWPRSettings, "w_gen", 1.0, "lwpr.w_gen"),
        (LWPRSettings, "forgetting", 1.5, "lwpr.forgetting"),
        (LWPRSettings, "n_projections", 0, "lwpr.n_projections"),
        (LWPRSettings, "max_fields", 2.5, "lwpr.max_fields"),
        (LWPRSettings, "when_full", "evict", "lwpr.when_full"),
        (LWPRSettings, "max_updates_per_step", True, "lwpr.max_updates_per_step"),
        (LWPRSettings, "w_prune_min", 0.5, "lwpr.w_prune_min"),
        (LWPRSettings, "pls_ridge", 0.0, "lwpr.pls_ridge"),
        (ISSGPRSettings, "n_frequencies", 0, "issgpr.n_frequencies"),
        (ISSGPRSettings, "signal_std", -1.0, "issgpr.signal_std"),
        (ISSGPRSettings, "noise_std", float("inf"), "issgpr.noise_std"),
        (ISSGPRSettings, "seed", -3, "issgpr.seed"),
        (ISSGPRSettings, "gram_update", "qr", "issgpr.gram_update"),
    ],
)
def test_bad_field_raises_value_error_naming_it(cls, field, value, match):
    with pytest.raises(ValueError, match=match) as info:
        dataclasses.replace(cls(), **{field: value})
    msg = str(info.value)
    shown = [repr(value)] + ([repr(v) for v in value] if isinstance(value, tuple) else [])
    assert any(text in msg for text in shown), msg  # the offending value is quoted


def test_defaults_are_valid_and_frozen():
    s = AdaptationSettings()
    assert s.kind == "none" and s.learned_outputs == (3, 4, 5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.kind = "lwpr"  # type: ignore[misc]
    # the defaults describe the 9-dimensional quadrotor input (x (6), u (3))
    assert len(LWPRSettings().length_scales) == len(ISSGPRSettings().length_scales) == 9


@pytest.fixture(scope="module")
def model():
    return QuadrotorTranslational(QUADROTOR_0_79KG)


def test_factory_builds_the_selected_learner(model):
    for kind, cls in (("observer", LuenbergerObserver), ("lwpr", LWPR), ("issgpr", ISSGPR)):
        adapt = make_adaptation(AdaptationSettings(kind=kind), model, DT_S)
        assert isinstance(adapt.learner, cls)
        assert (adapt.learner.n_inputs, adapt.learner.n_outputs) == (9, 3)
    assert make_adaptation(AdaptationSettings(), model, DT_S).learner is None


@pytest.mark.parametrize(
    "settings, match",
    [
        (AdaptationSettings(kind="lwpr", lwpr=LWPRSettings(length_scales=(1.0,) * 6)),
         "lwpr.length_scales"),
        (AdaptationSettings(kind="issgpr", issgpr=ISSGPRSettings(length_scales=(1.0,) * 10)),
         "issgpr.length_scales"),
        (AdaptationSettings(kind="observer", observer=ObserverSettings(gain_per_s=1e4)),
         "observer.gain_per_s"),
        (AdaptationSettings(kind="observer", learned_outputs=(3, 6)),
         "adaptation.learned_outputs"),
        (AdaptationSettings(kind="observer", lowpass_cutoff_hz=60.0),
         "adaptation.lowpass_cutoff_hz"),
    ],
)
def test_factory_errors_name_the_field(model, settings, match):
    with pytest.raises(ValueError, match=match):
        make_adaptation(settings, model, DT_S)


def test_factory_rejects_a_bad_period(model):
    with pytest.raises(ValueError, match="dt_s"):
        make_adaptation(AdaptationSettings(), model, float("nan"))
    with pytest.raises(ValueError, match="settings"):
        make_adaptation({"kind": "lwpr"}, model, DT_S)  # type: ignore[arg-type]
