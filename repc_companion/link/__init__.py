"""repc_companion.link: the MAVLink edge (the only package that imports pymavlink).

Modules: ``codec`` (pure: messages <-> frozen dataclasses, encoders), ``covariance`` (pure:
NaN-aware upper-triangle unpacking), ``measurement_noise`` (pure: VO quality / covariance ->
V), ``signing`` (key files), ``connection`` (asyncio ``MavlinkConnection``). Nothing is imported
eagerly here, so ``import repc_companion.link.codec`` does not pull in asyncio.
"""
