"""The SITL demo: the bundled plant and the daemon as separate processes on loopback."""
