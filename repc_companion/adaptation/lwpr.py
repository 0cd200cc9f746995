"""Locally Weighted Projection Regression (paper sect. 2.4.1; Vijayakumar et al. 2005).

Element-wise outputs with receptive fields shared across the outputs. Every field has the same
fixed distance metric ``D = diag(1 / length_scales**2)`` (no distance-metric adaptation); with a
fixed D the field-creation rule (no field activated above ``w_gen``) depends on the inputs only,
so separate per-output models would create exactly these fields. Inputs are scaled by
``1 / length_scales`` once, so a field is the unit Gaussian around its centre ``c_j``:

    w_j(zeta) = exp(-1/2 |s - c_j|^2),  s = zeta / length_scales

Each field j keeps, per output i, an incremental partial-least-squares model with forgetting
(Vijayakumar et al. 2005): weighted means ``x0_j`` and ``beta0_ji``, R projection directions
``u_r`` and the statistics SS_r, SR_r, SZ_r giving ``beta_r = SR_r / (SS_r + ridge)`` and
``p_r = SZ_r / (SS_r + ridge)``. The paper's prediction (sect. 2.4.1)

    rho^_i(zeta) = sum_j w_j(zeta) yhat_ji(zeta) / sum_j w_j(zeta)

uses the local linear models ``yhat_ji`` (the PLS form of alpha_j + beta_j^T (zeta - m_j)).
Bounded cost: one batched activation over at most ``max_fields`` centres, then the
``max_updates_per_step`` / ``max_predict_fields`` most activated fields only.

With the compiled kernel (``kernels``) ``update`` and ``predict`` are each one C call on the
same preallocated arrays (activations, field creation, the PLS updates, the prediction); the
numpy code below is the reference it is tested against.
"""

from __future__ import annotations

import math

import numpy as np

from repc_companion.adaptation import kernels
from repc_companion.adaptation.issgpr import inverse_length_scales
from repc_companion.adaptation.settings import LWPRSettings
from repc_companion.adaptation.status import SampleStatus

_TINY = 1e-300


class _Layout:
    """Offsets of one field's statistics in a flat row (one gather/scatter per step).

    The forgotten statistics (W, u, SS, SR, SZ) are contiguous so that the forgetting factor is
    applied to all of them with one multiplication.
    """

    def __init__(self, d: int, p: int, r: int) -> None:
        self.d, self.p, self.r = d, p, r
        sizes = {
            "w_sum": 1,  # forgotten weight sum W
            "u": p * r * d,  # projection directions u_r (unnormalized)
            "ss": p * r,
            "sr": p * r,
            "sz": p * r * d,
            "x0": d,  # weighted input mean (scaled units)
            "beta0": p,  # weighted output mean
        }
        self.slices = {}
        off = 0
        for k, v in sizes.items():
            self.slices[k] = slice(off, off + v)
            off += v
        self.width = off
        self.forgotten = slice(0, self.slices["sz"].stop)

    def views(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Shaped views into ``rows`` (k, width)."""
        k, (d, p, r) = rows.shape[0], (self.d, self.p, self.r)
        s = self.slices
        return {
            "w_sum": rows[:, s["w_sum"]].reshape(k),
            "x0": rows[:, s["x0"]],
            "beta0": rows[:, s["beta0"]],
            "u": rows[:, s["u"]].reshape(k, p, r, d),
            "ss": rows[:, s["ss"]].reshape(k, p, r),
            "sr": rows[:, s["sr"]].reshape(k, p, r),
            "sz": rows[:, s["sz"]].reshape(k, p, r, d),
        }


class LWPR:
    """LWPR learner with shared fixed-metric receptive fields, input (d,), outputs (p,).

    Parameters
    ----------
    settings : LWPRSettings
        ``len(settings.length_scales)`` must equal ``n_inputs``.
    n_inputs, n_outputs : int
        d and p.
    impl : {"auto", "c", "numpy"}
        Implementation of ``update`` / ``predict`` (see ``kernels.resolve``).

    Attributes
    ----------
    impl : {"c", "numpy"}
        The implementation that runs.
    n_fields : int
        Receptive fields created so far (<= ``settings.max_fields``).
    centres : ndarray, shape (n_fields, d)
        Field centres in input units (read-only view).
    n_refused_fields : int
        Samples that asked for a new field when the cap was reached (``when_full=refuse``).
    n_replaced_fields : int
        Fields re-used for a new centre at the cap (``when_full=replace_least_recent``).
    """

    def __init__(self, settings: LWPRSettings, n_inputs: int, n_outputs: int,
                 impl: str = "auto") -> None:
        if len(settings.length_scales) != n_inputs:
            raise ValueError(
                f"lwpr.length_scales has {len(settings.length_scales)} entries, the learner "
                f"input has {n_inputs} (x then u)"
            )
        self.settings = settings
        self.n_inputs, self.n_outputs = n_inputs, n_outputs
        self._inv_scale = inverse_length_scales(settings.length_scales)
        self._layout = _Layout(n_inputs, n_outputs, settings.n_projections)
        cap = settings.max_fields
        self._c = np.zeros((cap, n_inputs))  # centres, scaled units
        self._c_sq = np.zeros(cap)  # |c_j|^2, for the batched distance
        self._lam, self._ridge = settings.forgetting, settings.pls_ridge
        self._stats = np.zeros((cap, self._layout.width))
        # Cached local linear models yhat = offset + slope (s - c) (the paper's alpha_j,
        # beta_j), refreshed whenever a field is updated: (cap, p) and (cap, p, d).
        self._offset = np.zeros((cap, n_outputs))
        self._slope = np.zeros((cap, n_outputs, n_inputs))
        self._last_used = np.zeros(cap, dtype=np.int64)  # sample count of the last update
        # n_fields, n_samples, n_refused_fields, n_replaced_fields (shared with the kernel)
        self._counts = np.zeros(4, dtype=np.int64)
        self.impl = kernels.resolve(impl)
        kernels.announce("lwpr", self.impl, kernels.why_not_compiled())
        if self.impl == "c":
            kernel = kernels.compiled.LwprKernel(
                inv_scale=self._inv_scale, centres=self._c, centres_sq=self._c_sq,
                stats=self._stats, offset=self._offset, slope=self._slope,
                last_used=self._last_used, counts=self._counts, n_inputs=n_inputs,
                n_outputs=n_outputs, n_projections=settings.n_projections, max_fields=cap,
                max_updates_per_step=settings.max_updates_per_step,
                max_predict_fields=settings.max_predict_fields, forgetting=float(self._lam),
                pls_ridge=float(self._ridge), w_gen=settings.w_gen,
                w_prune_min=settings.w_prune_min,
                replace=settings.when_full == "replace_least_recent",
                statuses=kernels.STATUSES, empty=np.empty, asarray=kernels.asarray_f64)
            # one C call per update / prediction: the kernel's methods replace the numpy ones
            self.update, self.predict = kernel.update, kernel.predict

    def _counter(i: int, doc: str):  # a property factory, used in the class body only
        def get(self) -> int:
            return int(self._counts[i])

        def set_(self, value: int) -> None:
            self._counts[i] = value

        return property(get, set_, doc=doc)

    n_fields = _counter(0, "Receptive fields created so far (<= max_fields).")
    n_samples = _counter(1, "Samples learned (accepted) since construction or a clear.")
    n_refused_fields = _counter(2, "New fields refused at the cap (when_full = refuse).")
    n_replaced_fields = _counter(3, "Fields re-used at the cap (replace_least_recent).")
    del _counter

    # -- activations ---------------------------------------------------------------------
    def _activations(self, s: np.ndarray) -> np.ndarray:
        """w_j(s) = exp(-|s - c_j|^2 / 2) for all fields (n_fields,), one matrix-vector product.

        ``|s - c|^2 = |c|^2 - 2 c.s + |s|^2``, clipped at 0 against rounding.
        """
        n = self.n_fields
        dist2 = self._c_sq[:n] - 2.0 * (self._c[:n] @ s) + s @ s
        return np.exp(-0.5 * np.maximum(dist2, 0.0))

    def _select(self, w: np.ndarray, k_max: int) -> np.ndarray:
        """Indices of the at most ``k_max`` most activated fields above ``w_prune_min``."""
        if w.shape[0] > k_max:
            idx = np.argpartition(w, w.shape[0] - k_max)[-k_max:]
        else:
            idx = np.arange(w.shape[0])
        return idx[w[idx] > self.settings.w_prune_min]

    # -- learning ------------------------------------------------------------------------
    def update(self, zeta: np.ndarray, rho: np.ndarray) -> SampleStatus:
        """Learn one sample (zeta (d,), rho (p,)); creates a field if none is activated."""
        if not math.isfinite(zeta.sum() + rho.sum()):  # any NaN/Inf (or absurd overflow)
            return SampleStatus.REJECTED_NONFINITE
        s = zeta * self._inv_scale
        w = self._activations(s)
        if w.shape[0] == 0 or w.max() < self.settings.w_gen:
            w = self._new_field(s, w)
        idx = self._select(w, self.settings.max_updates_per_step)
        self.n_samples += 1
        if idx.shape[0] == 0:
            return SampleStatus.ACCEPTED  # nothing close enough; the cap was hit
        rows = self._stats[idx]  # gathered copy (k, width)
        offset, slope = self._pls_update(rows, s, rho, w[idx], self._c[idx])
        if not math.isfinite(offset.sum() + slope.sum()):
            return SampleStatus.REJECTED_NUMERICS  # nothing was written back
        self._stats[idx] = rows
        self._offset[idx] = offset
        self._slope[idx] = slope
        self._last_used[idx] = self.n_samples
        return SampleStatus.ACCEPTED

    def _new_field(self, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Place a field at ``s`` (scaled); returns the activations including it."""
        if self.n_fields < self.settings.max_fields:
            j = self.n_fields
            self.n_fields += 1
            w = np.append(w, 1.0)
        elif self.settings.when_full == "replace_least_recent":
            j = int(np.argmin(self._last_used[: self.n_fields]))
            self.n_replaced_fields += 1
            w = w.copy()
            w[j] = 1.0
        else:
            self.n_refused_fields += 1
            return w
        self._c[j] = s
        self._c_sq[j] = s @ s
        self._stats[j] = 0.0
        self._offset[j] = 0.0
        self._slope[j] = 0.0
        return w

    def _pls_update(self, rows: np.ndarray, s: np.ndarray, y: np.ndarray, w: np.ndarray,
                    centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Incremental PLS step (Vijayakumar et al. 2005) on k fields, in place.

        ``rows`` (k, width) gathered statistics, ``s`` (d,) scaled input, ``y`` (p,),
        ``w`` (k,) activations, ``centres`` (k, d). Per projection r (z_1 = s - x0,
        res_0 = y - beta0)::

            u_r += w z_r res_{r-1};  s_r = uh_r . z_r  (uh_r = u_r / |u_r|)
            SS_r += w s_r^2;  SR_r += w s_r res_{r-1};  SZ_r += w s_r z_r   (after *= lam)
            beta_r = SR_r / (SS_r + ridge);  p_r = SZ_r / (SS_r + ridge)
            z_{r+1} = z_r - s_r p_r;  res_r = res_{r-1} - s_r beta_r

        Returns the refreshed local linear models: the PLS chain is linear in the input,
        ``yhat - beta0 = sum_r beta_r v_r . (s - x0)`` with
        ``v_r = uh_r^T (I - p_{r-1} uh_{r-1}^T) ... (I - p_1 uh_1^T)``, so
        offset (k, p) = yhat at the centre and slope (k, p, d) = sum_r beta_r v_r.
        """
        v = self._layout.views(rows)
        lam, ridge = self._lam, self._ridge
        a_new = (w / (lam * v["w_sum"] + w))[:, None]
        x0, b0 = v["x0"], v["beta0"]
        x0 += a_new * (s - x0)  # x0 <- (lam W x0 + w s) / (lam W + w)
        b0 += a_new * (y - b0)
        if lam != 1.0:
            rows[:, self._layout.forgotten] *= lam  # W, u, SS, SR, SZ <- lam * (...)
        v["w_sum"] += w
        z = (s - x0)[:, None, :]  # (k, 1, d): shared by the outputs until the first deflation
        res = y - b0  # (k, p)
        w2 = w[:, None]
        slope = np.zeros((*v["u"].shape[:2], s.shape[0]))
        done: list[tuple[np.ndarray, np.ndarray]] = []  # (uh_q, p_q) of earlier projections
        n_proj = self.settings.n_projections
        for r in range(n_proj):
            u_r, sz_r = v["u"][:, :, r, :], v["sz"][:, :, r, :]
            ss_r, sr_r = v["ss"][:, :, r], v["sr"][:, :, r]
            u_r += (w2 * res)[:, :, None] * z
            uh = u_r / np.sqrt(np.maximum(np.einsum("kpd,kpd->kp", u_r, u_r), _TINY))[..., None]
            proj = (z * uh).sum(-1)  # s_r (z broadcasts over the outputs at r = 0)
            q = w2 * proj
            ss_r += q * proj
            sr_r += q * res
            sz_r += q[:, :, None] * z
            inv_ss = 1.0 / (ss_r + ridge)
            beta = sr_r * inv_ss
            v_r = uh
            for uh_q, p_q in reversed(done):  # apply (I - p_q uh_q^T) from the left
                v_r = v_r - np.einsum("kpd,kpd->kp", v_r, p_q)[..., None] * uh_q
            slope += beta[:, :, None] * v_r
            if r + 1 < n_proj:  # deflate for the next projection
                p_r = sz_r * inv_ss[:, :, None]
                done.append((uh, p_r))
                z = z - proj[:, :, None] * p_r
                res = res - proj * beta
        offset = b0 + np.einsum("kpd,kd->kp", slope, centres - x0)
        return offset, slope

    # -- prediction ----------------------------------------------------------------------
    def predict(self, zeta: np.ndarray) -> np.ndarray:
        """Weighted local predictions (p,); zeros where no field is activated."""
        if self.n_fields == 0 or not math.isfinite(zeta.sum()):
            return np.zeros(self.n_outputs)
        s = zeta * self._inv_scale
        w = self._activations(s)
        idx = self._select(w, self.settings.max_predict_fields)
        if idx.shape[0] == 0:
            return np.zeros(self.n_outputs)
        wk = w[idx]
        # yhat_j = alpha_j + beta_j^T (s - m_j) for the selected fields, (k, p)
        yhat = self._offset[idx] + (self._slope[idx] @ (s - self._c[idx])[:, :, None])[..., 0]
        return wk @ yhat / wk.sum()  # the paper's sum_j w_j yhat_j / W

    @property
    def centres(self) -> np.ndarray:
        """Field centres (n_fields, d) in input units (0 for inputs with length scale inf)."""
        c = self._c[: self.n_fields] / np.where(self._inv_scale > 0, self._inv_scale, np.inf)
        c.setflags(write=False)
        return c

    def reset(self, clear: bool) -> None:
        """``clear`` removes every field; re-anchoring keeps them (nothing transient here)."""
        if clear:
            self.n_fields = 0
            self.n_refused_fields = 0
            self.n_replaced_fields = 0
            self.n_samples = 0
            self._last_used[:] = 0
