"""repc_companion.link"""
