"""repc-companion: Robust Experience-driven Predictive Control flight service."""

__version__ = "0.1.0"
