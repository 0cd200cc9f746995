"""Optional compiled kernels with their numpy reference as the fallback (pure: no I/O).

A package's kernel module (``control.kernels``, ``adaptation.kernels``) declares one
``OptionalKernel``: the extension is imported if it was built (``pip install`` with a C
compiler), an API number guards against a stale build, and an environment variable can force
the numpy implementation. ``resolve`` turns a requested implementation into the one that runs.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable

IMPLS = ("auto", "c", "numpy")


class OptionalKernel:
    """The compiled module ``module`` (or None) and the rules for choosing it.

    Parameters
    ----------
    module : str
        Dotted name of the extension.
    env_var : str
        ``<env_var>=numpy`` forces the numpy implementation (read on every ``resolve``).
    label : str
        What the extension is, for the reasons given (e.g. "compiled tube kernel").
    api : int, optional
        The extension's ``API`` attribute must equal it; otherwise the build is stale and
        numpy runs (a stale kernel must never be called with new argument lists).
    """

    def __init__(self, module: str, env_var: str, label: str, api: int | None = None):
        self.env_var = env_var
        try:
            self.compiled = importlib.import_module(module)
        except ImportError as exc:  # no compiler at install time: numpy runs
            self.compiled = None
            self.unavailable_reason = f"{label} not built ({exc})"
            return
        self.unavailable_reason = ""
        if api is not None and getattr(self.compiled, "API", None) != api:
            self.unavailable_reason = (f"{label} is stale (API "
                                       f"{getattr(self.compiled, 'API', '?')}, expected {api}; "
                                       "reinstall)")
            self.compiled = None

    def why_not_compiled(self, supported: bool = True) -> str:
        """Empty when ``auto`` would run the compiled kernel, else the reason (one phrase)."""
        if self.compiled is None:
            return self.unavailable_reason
        if os.environ.get(self.env_var, "").strip().lower() == "numpy":
            return f"{self.env_var}=numpy"
        if not supported:
            return "no compiled kernel for this configuration"
        return ""

    def resolve(self, impl: str = "auto", supported: bool = True) -> str:
        """``"c"`` or ``"numpy"`` for a requested ``impl`` in ``IMPLS``.

        ``auto``: the compiled kernel when it is built, ``supported`` by the configuration and
        not disabled by the environment; ``c`` raises ValueError when that is not possible
        (tests and benchmarks that must measure it).
        """
        if impl not in IMPLS:
            raise ValueError(f"impl must be one of {', '.join(IMPLS)}; got {impl!r}")
        if impl == "numpy":
            return "numpy"
        reason = self.why_not_compiled(supported)
        if impl == "c" and reason:
            raise ValueError(f"impl='c' is not available: {reason}")
        return "numpy" if reason else "c"


# ---------------------------------------------------------------- Python-fallback fast paths
# The link's, vehicle's and service's compiled fast paths have Python code (not numpy) as
# their reference: their switches are "auto" | "c" | "python", and the environment variable
# forces the fallback with "python" or "numpy" (the value the numpy kernels' switches take).

FALLBACK_IMPLS = ("auto", "c", "python")
_FORCE_FALLBACK = ("python", "numpy")


def fallback_reason(compiled, unavailable_reason: str, env_var: str) -> str:
    """Empty when ``auto`` runs the compiled module ``compiled``, else the reason (one
    phrase): not built or stale (``unavailable_reason``), or ``env_var`` forcing Python."""
    if compiled is None:
        return unavailable_reason
    value = os.environ.get(env_var, "").strip().lower()
    if value in _FORCE_FALLBACK:
        return f"{env_var}={value}"
    return ""


def choose_compiled(impl: str, reason: Callable[[], str]) -> bool:
    """Whether a requested ``impl`` runs the compiled module; ``reason()`` is
    :func:`fallback_reason` (asked unless ``impl`` is "python"). ``c`` raises ValueError when
    it cannot run (tests and benchmarks that must measure it)."""
    if impl not in FALLBACK_IMPLS:
        raise ValueError(f"impl must be one of {', '.join(FALLBACK_IMPLS)}; got {impl!r}")
    if impl == "python":
        return False
    why = reason()
    if impl == "c" and why:
        raise ValueError(f"impl='c' is not available: {why}")
    return not why


def describe_choice(running: bool, reason: Callable[[], str]) -> str:
    """One phrase for benchmarks: "c", or "python (why)"."""
    if running:
        return "c"
    why = reason()
    return f"python ({why})" if why else "python (selected)"
