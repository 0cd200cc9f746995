"""repc_companion.telemetry"""
