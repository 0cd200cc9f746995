"""Build of the optional compiled learner kernels (metadata lives in pyproject.toml).

``repc_companion.adaptation._kernels`` is a plain CPython C extension (no numpy C API). It is
optional: without a C compiler the package still installs and the numpy learners run. So are
``control._tube_kernel``, ``link._odometry``, ``vehicle._setpoint`` and ``service._estimate``
(Python/numpy fallbacks).
"""

import sys

from setuptools import Extension, setup

_FLAGS = [] if sys.platform == "win32" else ["-O3", "-fopenmp-simd", "-fno-math-errno",
                                             "-std=gnu11"]

setup(
    ext_modules=[
        Extension(
            "repc_companion.adaptation._kernels",
            sources=["repc_companion/adaptation/_kernels.c"],
            extra_compile_args=_FLAGS,
            optional=True,
        ),
        # control/: the tube's box bounds (eqs. 3, 7, 8) in one call; numpy fallback in tube.py.
        Extension(
            "repc_companion.control._tube_kernel",
            sources=["repc_companion/control/_tube_kernel.c"],
            extra_compile_args=_FLAGS,
            optional=True,
        ),
        # link/: the ODOMETRY builder of the UDP fast path, bit-identical to
        # codec.odometry_from_fields (no FMA contraction); Python fallback in odometry_native.py.
        Extension(
            "repc_companion.link._odometry",
            sources=["repc_companion/link/_odometry.c"],
            extra_compile_args=_FLAGS + ([] if sys.platform == "win32"
                                         else ["-ffp-contract=off"]),
            optional=True,
        ),
        # vehicle/: the attitude + thrust setpoint of the loop in one call, the Python reference's
        # arithmetic (no FMA contraction); Python fallback in attitude.py / setpoint_native.py.
        Extension(
            "repc_companion.vehicle._setpoint",
            sources=["repc_companion/vehicle/_setpoint.c"],
            extra_compile_args=_FLAGS + ([] if sys.platform == "win32"
                                         else ["-ffp-contract=off"]),
            optional=True,
        ),
        # service/: the loop's state estimate (x, cov, V) in one call, the Python reference's
        # arithmetic (no FMA contraction); Python fallback in cycle.py / estimate_native.py.
        Extension(
            "repc_companion.service._estimate",
            sources=["repc_companion/service/_estimate.c"],
            extra_compile_args=_FLAGS + ([] if sys.platform == "win32"
                                         else ["-ffp-contract=off"]),
            optional=True,
        ),
    ]
)
