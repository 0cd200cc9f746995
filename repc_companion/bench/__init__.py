"""Benchmarks that print figures (timings never live in pass/fail tests)."""
