"""Physical constants shared by the vehicle models (SI units)."""

from __future__ import annotations

GRAVITY_M_S2 = 9.80665
"""Standard gravity (m/s^2); +z points down in NED, so gravity is ``+GRAVITY_M_S2 * e_z``."""
