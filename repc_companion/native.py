"""Optional compiled kernels with their numpy reference as the fallback (pure: no I/O).

A package's kernel module (``control.kernels``, ``adaptation.kernels``) declares one
``OptionalKernel``: the extension is imported if it was built (``pip install`` with a C
compiler), an API number guards against a stale build, and an environment variable can force
the numpy implementation. ``resolve`` turns a requested implementation into the one that runs.
"""

from __future__ import annotations

import importlib
import os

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
