"""repc_companion.native.OptionalKernel: a missing or stale extension runs numpy with a reason;
the environment variable forces numpy; ``c`` is refused when it cannot run."""

from __future__ import annotations

import sys
import types

import pytest

from repc_companion.native import OptionalKernel


def test_missing_extension_runs_numpy_and_says_why():
    k = OptionalKernel("repc_companion._no_such_kernel", "REPC_TEST_KERNELS", "test kernel")
    assert k.compiled is None
    assert k.resolve("auto") == "numpy"
    assert "test kernel not built" in k.why_not_compiled()
    with pytest.raises(ValueError, match="not available"):
        k.resolve("c")


def test_stale_api_is_not_used(monkeypatch):
    fake = types.ModuleType("repc_companion._fake_kernel")
    fake.API = 1
    monkeypatch.setitem(sys.modules, fake.__name__, fake)
    stale = OptionalKernel(fake.__name__, "REPC_TEST_KERNELS", "fake kernel", api=2)
    assert stale.compiled is None
    assert "stale (API 1, expected 2" in stale.why_not_compiled()
    current = OptionalKernel(fake.__name__, "REPC_TEST_KERNELS", "fake kernel", api=1)
    assert current.compiled is fake and current.resolve("auto") == "c"


def test_environment_and_configuration_choose_numpy(monkeypatch):
    fake = types.ModuleType("repc_companion._fake_kernel2")
    monkeypatch.setitem(sys.modules, fake.__name__, fake)
    k = OptionalKernel(fake.__name__, "REPC_TEST_KERNELS", "fake kernel")
    assert k.resolve("auto") == "c" and k.resolve("numpy") == "numpy"
    assert k.resolve("auto", supported=False) == "numpy"
    monkeypatch.setenv("REPC_TEST_KERNELS", "numpy")
    assert k.resolve("auto") == "numpy" and k.why_not_compiled() == "REPC_TEST_KERNELS=numpy"
    with pytest.raises(ValueError, match="impl must be one of"):
        k.resolve("fortran")
