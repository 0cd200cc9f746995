"""repc_companion.control"""
