"""The campaign plan: scenario x controller variant x seed.

A variant is a directory name under ``runs/<scenario>/`` plus the demo options that fly it
(``--controller`` and ``--set`` overrides). Fixed-bound variants depend on the scenario's
Robust EPC flights: their bound is a fraction of the largest bound Robust EPC applied, read
from those flights' tube channel when they are finished.

The paper's comparisons fly the paper's cost (``controller.feedforward=false``: every
controller centred on hover + the learned compensation, as the paper's baselines are). The
daemon's default, the reference feed-forward, is flown as separate ``-ff`` variants and
reported beside them, not in the paper's claims.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

#: R-MPC's online QP horizon (``--controller rmpc`` uses controller.intermediate_horizon).
RMPC_HORIZON = 10
#: Robust EPC's (and EPC's) horizon.
EPC_HORIZON = 25
#: Fixed-bound variants: fractions of the largest bound Robust EPC applied in the scenario.
FIXED_SCALES = (1.0, 0.75, 0.5)
#: The paper's cost for its comparisons; a variant's own ``sets`` come after and may undo it.
PAPER_COST = "controller.feedforward=false"
FEEDFORWARD = ("controller.feedforward=true",)


@dataclass(frozen=True)
class Variant:
    """One compared controller: ``name`` (directory), demo ``controller`` mode, overrides."""

    name: str
    controller: str
    adaptation: str = "lwpr"
    sets: tuple[str, ...] = ()
    fixed_scale: float | None = None       # fixed-bound: fraction of Robust EPC's max bound

    def overrides(self) -> list[str]:
        horizon = {"rmpc": f"controller.intermediate_horizon={RMPC_HORIZON}"}.get(
            self.controller, f"controller.horizon={EPC_HORIZON}")
        return [horizon, f"adaptation.kind={self.adaptation}", PAPER_COST, *self.sets]


@dataclass(frozen=True)
class RunSpec:
    scenario: str
    variant: Variant
    seed: int
    sets: tuple[str, ...] = ()      # campaign-wide overrides (evaluate --set), applied last

    def overrides(self) -> list[str]:
        return [*self.variant.overrides(), *self.sets]

    @property
    def key(self) -> str:
        return f"{self.scenario}/{self.variant.name}/{self.seed}"

    def record_path(self, out: Path) -> Path:
        return Path(out) / "runs" / self.scenario / self.variant.name / f"{self.seed}.json"

    @property
    def depends_on(self) -> str | None:
        """Variant whose finished flights this one needs (its bound), or None."""
        return "robust-epc" if self.variant.fixed_scale is not None else None


def _v(name, controller, adaptation="lwpr", **kw) -> Variant:
    return Variant(name, controller, adaptation, **kw)


ROBUST = _v("robust-epc", "robust-epc")
EPC = _v("epc", "epc")
RMPC = _v("rmpc", "rmpc")
#: The paper's reactive baseline is L1 adaptive control: the LQR/PD feedback with the L1
#: disturbance observer's compensation (sect. 3.2: "the proportional and derivative gains for
#: the L1 adaptive controller used as a baseline also match this LQR formulation").
REACTIVE = _v("reactive", "reactive", "observer")
FIXED = tuple(_v(f"fixed-bound-x{s:.2f}", "fixed-bound", fixed_scale=s) for s in FIXED_SCALES)


@dataclass(frozen=True)
class Entry:
    """Variants flown in a scenario with ``min(seeds, cap)`` seeds (cap None: all seeds)."""

    variants: tuple[Variant, ...]
    cap: int | None = None
    why: str = ""


@dataclass(frozen=True)
class Scenario:
    name: str
    entries: tuple[Entry, ...] = field(default_factory=tuple)


#: The full campaign (R1-R6 and the issue's acceptance). Seed caps keep it inside the
#: issue's 20-minute budget on a 2-core machine; linear_noise's three-way ordering gets them all.
CAMPAIGN: tuple[Scenario, ...] = (
    Scenario("linear_noise", (
        Entry((ROBUST, EPC, RMPC), None, "Fig. 12, acceptance: >= 10 seeds"),
        Entry((REACTIVE,), 2, "Fig. 12a (L1 reactive baseline)"),
        Entry((_v("epc-observer", "epc", "observer"), _v("epc-issgpr", "epc", "issgpr")), 1,
              "Fig. 9 (EPC violates with every adaptation strategy)"),
        Entry((_v("robust-epc-ff", "robust-epc", sets=FEEDFORWARD),
               _v("epc-ff", "epc", sets=FEEDFORWARD), _v("rmpc-ff", "rmpc", sets=FEEDFORWARD)),
              2, "beyond the paper: the daemon's default cost (reference feed-forward)"),
    )),
    Scenario("vertical_circle_noise_low", (
        Entry((ROBUST,), 2, "Fig. 14 belief propagation"),
        Entry(FIXED, 1, "Fig. 14 fixed bounds (max bound and smaller)"),
    )),
    Scenario("crosswind_linear", (
        Entry((_v("epc-observer", "epc", "observer"), _v("epc-lwpr", "epc", "lwpr"),
               _v("epc-issgpr", "epc", "issgpr")), 2, "Fig. 8 adaptation strategies"),
        Entry((REACTIVE,), 1, "Fig. 8 L1 reference"),
        Entry((_v("epc-none", "epc", "none"),), 1, "A3: the unadapted offset"),
    )),
    Scenario("fan_wind_circle", (
        Entry((_v("robust-epc", "robust-epc", "issgpr"),), 2, "Table 2, Fig. 19"),
        Entry((_v("robust-epc-lwpr", "robust-epc", "lwpr"),
               _v("robust-epc-none", "robust-epc", "none")), 2,
              "A4: the same laps with LWPR and without adaptation"),
        Entry((_v("epc", "epc", "issgpr"),), 1, "non-robust reference"),
        Entry((_v("robust-epc-ff", "robust-epc", "issgpr", sets=FEEDFORWARD),
               _v("robust-epc-none-ff", "robust-epc", "none", sets=FEEDFORWARD)), 2,
              "beyond the paper: the daemon's default cost (reference feed-forward)"),
    )),
    Scenario("hexarotor_vo", (
        Entry((ROBUST, EPC), 2, "Figs. 28-30"),
        Entry((_v("robust-epc-ff", "robust-epc", sets=FEEDFORWARD),), 1,
              "beyond the paper: the daemon's default cost (reference feed-forward)"),
    )),
    Scenario("aggressive_linear", (
        Entry((ROBUST,), 1, "Fig. 16"),
    )),
)

#: ``--quick``: the acceptance ordering on linear_noise only.
QUICK = (Scenario("linear_noise", (Entry((ROBUST, EPC, RMPC), None, "quick ordering"),)),)
QUICK_SEEDS = 2


def scenario_names(campaign=CAMPAIGN) -> list[str]:
    return [s.name for s in campaign]


def build(seeds: int, scenarios: list[str] | None = None, campaign=CAMPAIGN,
          sets: tuple[str, ...] = ()) -> list[RunSpec]:
    """Every flight of the plan, dependencies after what they depend on, seeds 0..N-1;
    ``sets`` (SECTION.KEY=YAML) go to every flight after its variant's own."""
    out: list[RunSpec] = []
    for sc in campaign:
        if scenarios is not None and sc.name not in scenarios:
            continue
        for entry in sc.entries:
            n = seeds if entry.cap is None else min(seeds, entry.cap)
            for seed in range(n):
                out += [RunSpec(sc.name, v, seed, tuple(sets)) for v in entry.variants]
    return sorted(out, key=lambda r: (r.depends_on is not None, r.seed))
