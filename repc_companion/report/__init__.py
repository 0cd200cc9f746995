"""repc_companion.report: ``repc-companion report LOG --out DIR``, one flight's plots (PNG) and
summary.md from a merged MCAP flight log (``flightlog`` reads it, ``plots`` draws, ``summary``
writes the markdown, ``command`` is the CLI)."""
