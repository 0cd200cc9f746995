"""The interface every learner/observer implements (pure, bounded time and memory per call)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from repc_companion.adaptation.status import SampleStatus


class Learner(Protocol):
    """Maps the learner input zeta = (x_{k-1}, u_{k-1}) (d,) to a residual estimate (p,).

    ``update`` consumes one sample whose values the caller has already checked to be finite;
    it returns ``ACCEPTED`` or a rejection (state unchanged), never raises on numbers.
    """

    n_inputs: int  # d
    n_outputs: int  # p

    def update(self, zeta: np.ndarray, rho: np.ndarray) -> SampleStatus:
        """Learn ``rho`` (p,) observed at ``zeta`` (d,)."""
        ...

    def predict(self, zeta: np.ndarray) -> np.ndarray:
        """Residual estimate at ``zeta`` (d,): new array (p,), zeros where nothing is known."""
        ...

    def reset(self, clear: bool) -> None:
        """``clear=True`` forgets everything; ``False`` re-anchors (drops transient state only)."""
        ...
