"""repc_companion.service"""
