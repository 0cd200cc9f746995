"""Locally Weighted Projection Regression (paper sect. 2.4.1; Vijayakumar et al. 2005).

Element-wise outputs with receptive fields shared across the outputs. Every field has the same
fixed distance metric ``D = diag(1 / length_scales**2)`` (no distance-metric adaptation); with a
fixed D the field-creation rule (no field activated above ``w_gen``) depends on the inputs only,
so separate per-output models would create exactly these fields. Inputs are scaled by
``1 / length_scales`` once, so a field is the unit Gaussian around its centre ``c_j``:

    w_j(zeta) = exp(-1/2 |s - c_j|^2),  s = zeta / length_scales

Each field j keeps, per output i, an incremental partial-least-squares model with forgetting
(Vijayakumar et al. 2005, Table 3): weighted means ``x0_j`` and ``beta0_ji``, R projection
directions ``u_r`` and the statistics SS_r, SR_r, SZ_r giving ``beta_r = SR_r / SS_r`` and
``p_r = SZ_r / SS_r``. The paper's prediction (sect. 2.4.1)

    rho^_i(zeta) = sum_j w_j(zeta) yhat_ji(zeta) / sum_j w_j(zeta)

uses the local linear models ``yhat_ji`` (the PLS form of alpha_j + beta_j^T (zeta - m_j)).
Bounded cost: one batched activation over at most ``max_fields`` centres, then the
``max_updates_per_step`` / ``max_predict_fields`` most activated fields only.
"""

from __future__ import annotations

import numpy as np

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

    Attributes
    ----------
    n_fields : int
        Receptive fields created so far (<= ``settings.max_fields``).
    centres : ndarray, shape (n_fields, d)
        Field centres in input units (read-only view).
    n_refused_fields : int
        Samples that asked for a new field when the cap was reached.
    """

    def __init__(self, settings: LWPRSettings, n_inputs: int, n_outputs: int) -> None:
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
        self._stats = np.zeros((cap, self._layout.width))
        # Cached local linear models yhat = offset + slope (s - c) (the paper's alpha_j,
        # beta_j), refreshed whenever a field is updated: (cap, p) and (cap, p, d).
        self._offset = np.zeros((cap, n_outputs))
        self._slope = np.zeros((cap, n_outputs, n_inputs))
        self.n_fields = 0
        self.n_refused_fields = 0

    # -- activations ---------------------------------------------------------------------
    def _activations(self, s: np.ndarray) -> np.ndarray:
        """w_j(s) for all fields (n_fields,)."""
        diff = self._c[: self.n_fields] - s
        return np.exp(-0.5 * np.einsum("ij,ij->i", diff, diff))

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
        if not (np.isfinite(zeta).all() and np.isfinite(rho).all()):
            return SampleStatus.REJECTED_NONFINITE
        s = zeta * self._inv_scale
        w = self._activations(s)
        if w.shape[0] == 0 or w.max() < self.settings.w_gen:
            if self.n_fields < self.settings.max_fields:
                self._c[self.n_fields] = s
                self._stats[self.n_fields] = 0.0
                self.n_fields += 1
                w = np.append(w, 1.0)
            else:
                self.n_refused_fields += 1
        idx = self._select(w, self.settings.max_updates_per_step)
        if idx.shape[0] == 0:
            return SampleStatus.ACCEPTED  # nothing close enough; the cap was hit
        rows = self._stats[idx]  # gathered copy (k, width)
        v = self._layout.views(rows)
        self._pls_update(rows, v, s, rho, w[idx])
        offset, slope = self._local_models(v, self._c[idx])
        if not (np.isfinite(offset).all() and np.isfinite(slope).all()):
            return SampleStatus.REJECTED_NUMERICS  # nothing was written back
        self._stats[idx] = rows
        self._offset[idx] = offset
        self._slope[idx] = slope
        return SampleStatus.ACCEPTED

    def _pls_update(self, rows: np.ndarray, v: dict[str, np.ndarray], s: np.ndarray,
                    y: np.ndarray, w: np.ndarray) -> None:
        """Incremental PLS step of Vijayakumar et al. (2005, Table 3) on k fields, in place.

        ``rows`` (k, width) the gathered statistics, ``v`` its views of shapes w_sum (k,),
        x0 (k, d), beta0 (k, p), u (k, p, R, d), ss/sr (k, p, R), sz (k, p, R, d);
        ``s`` (d,), ``y`` (p,), ``w`` (k,).
        """
        lam = self.settings.forgetting
        w_old = lam * v["w_sum"]
        a_new = (w / (w_old + w))[:, None]
        v["x0"] += a_new * (s - v["x0"])  # x0 <- (lam W x0 + w x) / (lam W + w)
        v["beta0"] += a_new * (y - v["beta0"])
        if lam != 1.0:
            rows[:, self._layout.forgotten] *= lam  # W, u, SS, SR, SZ <- lam * (...)
        v["w_sum"] += w
        z = np.repeat((s - v["x0"])[:, None, :], self.n_outputs, axis=1)  # (k, p, d)
        res = y - v["beta0"]  # (k, p)
        w2 = w[:, None]
        ridge = self.settings.pls_ridge
        for r in range(self.settings.n_projections):
            u_r, sz_r = v["u"][:, :, r, :], v["sz"][:, :, r, :]
            u_r += (w2 * res)[:, :, None] * z  # u_r += w z res_{r-1}
            norm2 = (u_r * u_r).sum(-1)
            proj = (z * u_r).sum(-1) / np.sqrt(np.maximum(norm2, _TINY))  # s_r
            q = w2 * proj
            v["ss"][:, :, r] += q * proj  # SS_r += w s_r^2
            v["sr"][:, :, r] += q * res  # SR_r += w s_r res_{r-1}
            sz_r += q[:, :, None] * z  # SZ_r += w s_r z
            inv_ss = 1.0 / (v["ss"][:, :, r] + ridge)
            z -= (proj * inv_ss)[:, :, None] * sz_r  # z <- z - s_r p_r, p_r = SZ_r / SS_r
            res = res - proj * inv_ss * v["sr"][:, :, r]  # res_r = res_{r-1} - s_r beta_r

    def _local_models(self, v: dict[str, np.ndarray], centres: np.ndarray):
        """The PLS chain as one linear map per field and output: yhat = offset + slope (s - c).

        With unit directions uh_r, ``s_r = uh_r . z_r`` and ``z_{r+1} = (I - p_r uh_r^T) z_r``,
        so ``yhat - beta0 = sum_r beta_r v_r . (s - x0)`` with
        ``v_r = uh_r^T (I - p_{r-1} uh_{r-1}^T) ... (I - p_1 uh_1^T)``.
        Returns offset (k, p) and slope (k, p, d).
        """
        ridge = self.settings.pls_ridge
        u = v["u"]
        uh = u / np.sqrt(np.maximum((u * u).sum(-1), _TINY))[..., None]  # (k, p, R, d)
        inv_ss = 1.0 / (v["ss"] + ridge)
        beta = v["sr"] * inv_ss  # (k, p, R)
        p_load = v["sz"] * inv_ss[..., None]  # (k, p, R, d)
        slope = np.zeros((*u.shape[:2], u.shape[3]))
        for r in range(self.settings.n_projections):
            vr = uh[:, :, r, :].copy()
            for q in range(r - 1, -1, -1):  # apply (I - p_q uh_q^T) from the left, q = r-1..1
                vr -= (vr * p_load[:, :, q, :]).sum(-1)[..., None] * uh[:, :, q, :]
            slope += beta[:, :, r, None] * vr
        # yhat(s) = beta0 + slope (s - x0) = offset + slope (s - c)
        offset = v["beta0"] + (slope * (centres - v["x0"])[:, None, :]).sum(-1)
        return offset, slope

    # -- prediction ----------------------------------------------------------------------
    def predict(self, zeta: np.ndarray) -> np.ndarray:
        """Weighted local predictions (p,); zeros where no field is activated."""
        if self.n_fields == 0 or not np.isfinite(zeta).all():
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
        c = self._c[: self.n_fields] / np.where(self._inv_scale > 0, self._inv_scale, np.inf)
        c.setflags(write=False)
        return c

    def reset(self, clear: bool) -> None:
        """``clear`` removes every field; re-anchoring keeps them (nothing transient here)."""
        if clear:
            self.n_fields = 0
            self.n_refused_fields = 0
