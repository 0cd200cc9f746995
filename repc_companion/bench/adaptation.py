"""`repc-companion bench-adaptation`: per-step cost of the model learners (issue 3).

For each learner on the 9-dimensional quadrotor input (x (6), u (3)) with 3 learned outputs it
prints the cost of one control cycle's learner work, ``update(zeta_{k-1}, rho_k)`` followed by
``predict(zeta_k)``, and of the whole adaptation cycle (``observe`` + ``correction``: nominal
prediction, gate, learner, filter, mapping):

* paced: sleep until the next period deadline (monotonic clock), then time one call, as in the
  100 Hz loop (work right after a sleep runs several times slower than in a tight loop here);
* tight: back to back;
* growth: p50 of the tight cost per block of samples over ``--growth-samples`` updates, to show
  that the cost does not grow with the number of samples seen (LWPR fills up to its field cap);
* predict only: the part that must precede the controller when the update is deferred until
  after the command is sent (the update does not need to be on the control path).

The stream's rows are split into lists of (d,) / (p,) arrays beforehand, so that a timed call
is the learner work and not the indexing of the stream. Each learner line names the
implementation that ran (``impl c``: the compiled kernel, ``impl numpy``: the reference).

OpenBLAS runs level-2 calls (the ISSGPR Gram update) on several threads; on a loaded 2-core
machine that was measured 10x slower. ``--blas-threads 1`` (default) limits the loaded OpenBLAS
libraries to one thread for the run; 0 leaves them as they are.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import math
import os
import time

import numpy as np

from repc_companion.adaptation import (
    AdaptationSettings,
    ISSGPRSettings,
    kernels,
    make_adaptation,
    make_learner,
)
from repc_companion.bench.pacing import Pacer
from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslational

DT_S = 0.01
LEARNERS = ("observer", "lwpr", "issgpr", "issgpr-cholesky")
_BLAS_PREFIXES = ("scipy_openblas", "openblas")
_BLAS_SUFFIXES = ("", "64_")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--learners", default="observer,lwpr,issgpr",
                        help=f"comma-separated subset of {','.join(LEARNERS)}")
    parser.add_argument("--n-frequencies", type=int, default=200, help="ISSGPR D")
    parser.add_argument("--paced-steps", type=int, default=600)
    parser.add_argument("--tight-steps", type=int, default=3000)
    parser.add_argument("--warmup-samples", type=int, default=20000,
                        help="samples learned before the paced/tight timing")
    parser.add_argument("--growth-samples", type=int, default=100_000,
                        help="total updates of the growth measurement (0 skips it)")
    parser.add_argument("--growth-blocks", type=int, default=10)
    parser.add_argument("--period-ms", type=float, default=10.0)
    parser.add_argument("--blas-threads", type=int, default=1,
                        help="limit OpenBLAS to this many threads (0: leave as is)")
    parser.add_argument("--seed", type=int, default=0)


def _openblas_thread_controls() -> list[tuple[str, object, object]]:
    """(library name, set_num_threads, get_num_threads) of every loaded OpenBLAS (ctypes)."""
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()})
    except OSError:
        return []
    out = []
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in _BLAS_PREFIXES:
            for suffix in _BLAS_SUFFIXES:
                setter = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                getter = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                if setter is not None and getter is not None:
                    out.append((path.rsplit("/", 1)[-1], setter, getter))
                    break
            else:
                continue
            break
    return out


@contextlib.contextmanager
def blas_threads(n: int):
    """Limit every loaded OpenBLAS to ``n`` threads inside the block, then restore.

    Yields the list of library names affected. Best effort (no OpenBLAS: nothing happens).
    """
    controls = _openblas_thread_controls()
    previous = [int(get()) for _, _, get in controls]
    for _, set_, _ in controls:
        set_(ctypes.c_int(n))
    try:
        yield [name for name, _, _ in controls]
    finally:
        for (_, set_, _), old in zip(controls, previous):
            set_(ctypes.c_int(old))


def _settings(name: str, n_frequencies: int) -> AdaptationSettings:
    if name.startswith("issgpr"):
        gram = "cholesky" if name == "issgpr-cholesky" else "inverse"
        return AdaptationSettings(kind="issgpr", issgpr=ISSGPRSettings(
            n_frequencies=n_frequencies, gram_update=gram))
    return AdaptationSettings(kind=name)


def _stream(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """zeta (n, 9) along a slowly wandering 3-D figure with a drag-like residual (n, 3).

    Wide enough (+-3 m, +-2 m/s) that LWPR keeps creating fields until its cap.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT_S
    freq = np.array([0.21, 0.17, 0.13])
    phase = rng.uniform(0, 2 * np.pi, 3)
    pos = 3.0 * np.sin(freq * t[:, None] + phase)
    vel = 3.0 * freq * np.cos(freq * t[:, None] + phase) * (1 + 0.5 * np.sin(0.011 * t))[:, None]
    u = np.array([0.0, 0.0, -QUADROTOR_0_79KG.gravity_m_s2]) + rng.normal(0, 0.8, (n, 3))
    zeta = np.hstack([pos, vel, u])
    rho = DT_S * (0.25 * (np.array([0.0, 6.0, 0.0]) - vel) + 0.1 * np.sin(pos))
    return zeta, rho + rng.normal(0, 2e-4, rho.shape)


def _time_calls(fn, steps: int, start: int, paced: bool, period_s: float) -> np.ndarray:
    """Run fn(i) for i = start..start+steps-1; per-call seconds (steps,)."""
    out = np.empty(steps)
    pacer = Pacer(paced, period_s)
    for j in range(steps):
        pacer.wait()
        t0 = time.perf_counter()
        fn(start + j)
        out[j] = time.perf_counter() - t0
    return out


def _fmt(samples_s: np.ndarray) -> str:
    p50, p99 = np.percentile(samples_s, [50, 99]) * 1e6
    return f"p50 {p50:8.1f} us  p99 {p99:8.1f} us"


def _bench_one(name: str, args, zeta: np.ndarray, rho: np.ndarray, model) -> None:
    settings = _settings(name, args.n_frequencies)
    learner = make_learner(settings, 9, DT_S)
    period_s = args.period_ms / 1e3
    n_total = zeta.shape[0]
    zeta_rows, rho_rows = list(zeta), list(rho)  # no numpy indexing inside the timed calls

    def learner_step(i: int) -> None:
        k = i % (n_total - 1)
        learner.update(zeta_rows[k], rho_rows[k])
        learner.predict(zeta_rows[k + 1])

    warm = min(args.warmup_samples, n_total - 1)
    for i in range(warm):
        learner.update(zeta_rows[i], rho_rows[i])
    pos = warm
    tight = _time_calls(learner_step, args.tight_steps, pos, False, period_s)
    pos += args.tight_steps
    paced = _time_calls(learner_step, args.paced_steps, pos, True, period_s)
    pos += args.paced_steps
    predict_tight = _time_calls(lambda i: learner.predict(zeta_rows[i % n_total]),
                                args.tight_steps, pos, False, period_s)
    predict_paced = _time_calls(lambda i: learner.predict(zeta_rows[i % n_total]),
                                args.paced_steps, pos, True, period_s)
    extra = f"  (impl {getattr(learner, 'impl', 'numpy')}"
    if hasattr(learner, "n_fields"):
        extra += f", fields {learner.n_fields}/{learner.settings.max_fields}"
    extra += ")"
    print(f"{name:16s} learner update+predict  tight {_fmt(tight)} | paced {_fmt(paced)}{extra}")
    print(f"{'':16s} learner predict only     tight {_fmt(predict_tight)} | paced "
          f"{_fmt(predict_paced)}")

    adapt = make_adaptation(settings, model, DT_S)
    adapt.learner = learner  # the warmed-up learner

    x_rows, u_rows = list(zeta[:, :6]), list(zeta[:, 6:])

    def cycle(i: int) -> None:
        k = i % (n_total - 1)
        x_prev, u_prev, x_k = x_rows[k], u_rows[k], x_rows[k + 1]
        adapt.observe(x_k, u_prev, x_prev)
        adapt.correction(x_k, u_prev)

    tight_c = _time_calls(cycle, args.tight_steps, pos, False, period_s)
    pos += args.tight_steps
    paced_c = _time_calls(cycle, args.paced_steps, pos, True, period_s)
    print(f"{'':16s} full cycle (observe+corr.) tight {_fmt(tight_c)} | paced {_fmt(paced_c)}")

    if args.growth_samples > 0:
        fresh = make_learner(settings, 9, DT_S)
        block = max(1, args.growth_samples // args.growth_blocks)
        cells = []
        for b in range(args.growth_blocks):

            def step(i: int, lr=fresh) -> None:
                k = i % (n_total - 1)
                lr.update(zeta_rows[k], rho_rows[k])
                lr.predict(zeta_rows[k + 1])

            t = _time_calls(step, block, b * block, False, period_s)
            cells.append(f"{np.percentile(t, 50) * 1e6:.0f}")
        seen = args.growth_blocks * block
        print(f"{'':16s} growth: tight p50 (us) per block of {block} samples up to {seen}: "
              + " ".join(cells))


def _validate(args) -> list[str]:
    """The learner names; UserError (one line, exit code 2) for a bad option."""
    from repc_companion.cli import UserError

    names = [s.strip() for s in args.learners.split(",") if s.strip()]
    bad = [n for n in names if n not in LEARNERS]
    if bad or not names:
        raise UserError(f"unknown learner(s) {', '.join(bad) or '(none)'}; choose from "
                        f"{', '.join(LEARNERS)}")
    if not (math.isfinite(args.period_ms) and args.period_ms > 0):
        raise UserError(f"--period-ms must be > 0, got {args.period_ms!r}")
    for flag, value, minimum in (("--paced-steps", args.paced_steps, 1),
                                 ("--tight-steps", args.tight_steps, 1),
                                 ("--growth-blocks", args.growth_blocks, 1),
                                 ("--n-frequencies", args.n_frequencies, 1),
                                 ("--warmup-samples", args.warmup_samples, 0),
                                 ("--growth-samples", args.growth_samples, 0),
                                 ("--blas-threads", args.blas_threads, 0)):
        if value < minimum:
            raise UserError(f"{flag} must be >= {minimum}, got {value}")
    return names


def run(args) -> int:
    names = _validate(args)
    if args.blas_threads > 0:
        with blas_threads(args.blas_threads) as libs:
            print(f"OpenBLAS limited to {args.blas_threads} thread(s): "
                  + (", ".join(libs) if libs else "none found"))
            return _run(args, names)
    print("OpenBLAS threads: left as configured by the environment")
    return _run(args, names)


def _run(args, names: list[str]) -> int:
    n_samples = max(args.warmup_samples + 2 * (args.tight_steps + args.paced_steps),
                    args.growth_samples) + 2
    zeta, rho = _stream(n_samples, args.seed)
    model = QuadrotorTranslational(QUADROTOR_0_79KG)
    print("learner kernels: " + ("compiled C (repc_companion.adaptation._kernels) for lwpr and "
                                 "issgpr (gram inverse); numpy otherwise"
                                 if not kernels.why_not_compiled()
                                 else f"numpy only ({kernels.why_not_compiled()})"))
    print(f"learner input d = 9 (x, u), outputs p = 3 (velocity residual), period "
          f"{args.period_ms:g} ms, warm-up {args.warmup_samples} samples, ISSGPR D = "
          f"{args.n_frequencies}")
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f} (other work inflates every figure, paced ones most)")
    for name in names:
        _bench_one(name, args, zeta, rho, model)
    return 0
