"""repc_companion.adaptation"""
