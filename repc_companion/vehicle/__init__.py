"""repc_companion.vehicle"""
