"""repc_companion.monitor: ``repc-companion monitor``, a live terminal view of a daemon over
Zenoh. ``view`` folds telemetry into a state and ``render`` turns it into text lines (both
pure); ``command`` is the CLI. Zenoh itself is only touched in ``telemetry.subscriber``."""
