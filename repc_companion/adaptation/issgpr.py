"""Incremental Sparse Spectrum Gaussian Process Regression (paper sect. 2.4.2).

Gijsberts and Metta (2013). The squared-exponential kernel
``k(a, b) = sigma^2 exp(-1/2 (a - b)^T M (a - b))`` is approximated by ``phi(a)^T phi(b)`` with
``phi(z) = sigma / sqrt(D) [cos(w_1^T z) .. cos(w_D^T z), sin(w_1^T z) .. sin(w_D^T z)]``
and ``w_j ~ N(0, M)`` (the paper interleaves cos/sin; the order is immaterial). Ridge
regression in this feature space, solved recursively, gives the GP predictive mean

    mean(z) = phi(z)^T w,   w = (sigma_n^2 I + Phi^T Phi)^-1 Phi^T y
    var(z)  = sigma_n^2 (1 + phi(z)^T (sigma_n^2 I + Phi^T Phi)^-1 phi(z))

(The paper prints the mean as rho^_k = rho^_{k-1} + phi^T rho_k; we implement the standard
predictive mean above, which is what the recursion computes.) Outputs are element-wise: the
features and the Gram factor are shared, one weight column per output. Memory and time per
sample are O(D^2), independent of the number of samples seen.

With the compiled kernel (``kernels``; ``gram_update = "inverse"``) ``update`` and ``predict``
are each one C call on the same state: features, the Sherman-Morrison update of P (packed
upper triangle, ``PackedInverseGram``), the weight update, the prediction.
"""

from __future__ import annotations

import numpy as np

from repc_companion.adaptation import kernels
from repc_companion.adaptation.gram import CholeskyGram, InverseGram, PackedInverseGram
from repc_companion.adaptation.settings import ISSGPRSettings
from repc_companion.adaptation.status import SampleStatus


def inverse_length_scales(length_scales: tuple[float, ...]) -> np.ndarray:
    """``1 / length_scales`` (d,), 0 for ``inf`` (that input is ignored)."""
    return 1.0 / np.asarray(length_scales, dtype=float)


class ISSGPR:
    """Element-wise ISSGPR learner, input (d,), outputs (p,).

    Parameters
    ----------
    settings : ISSGPRSettings
        ``len(settings.length_scales)`` must equal ``n_inputs``.
    n_inputs, n_outputs : int
        d and p.
    impl : {"auto", "c", "numpy"}
        Implementation of ``update`` / ``predict`` (see ``kernels.resolve``); the compiled one
        covers ``gram_update = "inverse"``.

    Attributes
    ----------
    impl : {"c", "numpy"}
        The implementation that runs.
    """

    def __init__(self, settings: ISSGPRSettings, n_inputs: int, n_outputs: int,
                 impl: str = "auto") -> None:
        if len(settings.length_scales) != n_inputs:
            raise ValueError(
                f"issgpr.length_scales has {len(settings.length_scales)} entries, the learner "
                f"input has {n_inputs} (x then u)"
            )
        self.settings = settings
        self.n_inputs, self.n_outputs = n_inputs, n_outputs
        n_freq = settings.n_frequencies
        rng = np.random.default_rng(settings.seed)
        # w_j ~ N(0, M), M = diag(1 / l^2): scale standard normals by 1 / l. Shape (D, d).
        self.frequencies = rng.standard_normal((n_freq, n_inputs)) * inverse_length_scales(
            settings.length_scales
        )
        self._scale = settings.signal_std / np.sqrt(n_freq)
        self.noise_var = settings.noise_std**2
        supported = settings.gram_update == "inverse"
        self.impl = kernels.resolve(impl, supported)
        kernels.announce("issgpr", self.impl, kernels.why_not_compiled(supported))
        self.weights = np.zeros((2 * n_freq, n_outputs))  # (2D, p)
        self._counts = np.zeros(1, dtype=np.int64)  # samples accepted
        if self.impl == "c":
            s = 2 * n_freq
            self.gram = PackedInverseGram(s, self.noise_var,
                                          kernels.huge_page_zeros(s * (s + 1) // 2))
            kernel = kernels.compiled.IssgprKernel(
                frequencies=self.frequencies, weights=self.weights, packed=self.gram.packed,
                pending_v=self.gram.pending_v, pending_c=self.gram.pending_c,
                counts=self._counts, n_frequencies=n_freq, n_inputs=n_inputs,
                n_outputs=n_outputs, scale=float(self._scale), statuses=kernels.STATUSES,
                empty=np.empty, asarray=kernels.asarray_f64)
            # one C call per update / prediction: the kernel's methods replace the numpy ones
            self.update, self.predict = kernel.update, kernel.predict
        else:
            gram_cls = CholeskyGram if settings.gram_update == "cholesky" else InverseGram
            self.gram = gram_cls(2 * n_freq, self.noise_var)

    @property
    def n_samples(self) -> int:
        """Samples accepted since construction or the last ``reset(clear=True)``."""
        return int(self._counts[0])

    @n_samples.setter
    def n_samples(self, value: int) -> None:
        self._counts[0] = value

    def features(self, zeta: np.ndarray) -> np.ndarray:
        """phi(zeta), shape (2D,) (a new array)."""
        n_freq = self.settings.n_frequencies
        arg = self.frequencies @ zeta
        phi = np.empty(2 * n_freq)
        np.cos(arg, out=phi[:n_freq])
        np.sin(arg, out=phi[n_freq:])
        phi *= self._scale
        return phi

    def update(self, zeta: np.ndarray, rho: np.ndarray) -> SampleStatus:
        """Add sample (zeta (d,), rho (p,)); O(D^2 + D p)."""
        if not (np.isfinite(zeta).all() and np.isfinite(rho).all()):
            return SampleStatus.REJECTED_NONFINITE
        phi = self.features(zeta)
        gain = self.gram.add(phi)  # k = G_new^-1 phi (s,)
        if gain is None:
            return SampleStatus.REJECTED_NUMERICS
        err = rho - phi @ self.weights  # a-priori error (p,)
        self.weights += np.outer(gain, err)  # w_new = w + k e: exact recursive ridge
        self.n_samples += 1
        return SampleStatus.ACCEPTED

    def predict(self, zeta: np.ndarray) -> np.ndarray:
        """Predictive mean (p,)."""
        return self.features(zeta) @ self.weights

    def predict_variance(self, zeta: np.ndarray) -> float:
        """Predictive variance (output units^2, the same for every output); diagnostics."""
        return self.noise_var * (1.0 + self.gram.quad(self.features(zeta)))

    def reset(self, clear: bool) -> None:
        """``clear`` forgets all samples; re-anchoring keeps them (nothing transient here)."""
        if clear:
            self.gram.reset()
            self.weights[:] = 0.0
            self.n_samples = 0
