"""repc_companion.telemetry: Zenoh telemetry and the MCAP flight log (the only package that
imports zenoh).

Modules: ``keys`` and ``schema`` (pure: key expressions, repc.v1 payload builders),
``settings`` (pure: ``TelemetrySettings`` and its Zenoh config fragments), ``publisher``
(``TelemetryPublisher``), ``mcap_log`` (``FlightLog``, ``read_channels``, ``merge_logs``).
Reference: docs/telemetry.md. Nothing is imported eagerly here.
"""
