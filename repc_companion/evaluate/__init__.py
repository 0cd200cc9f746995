"""`repc-companion evaluate`: the paper's comparisons (R1-R6) flown in lockstep SITL.

plan (which flights), runner (fly them in parallel, resumable records), aggregate (pool the
records, binomial intervals), claims (the issue's acceptance and the paper's claims),
results_md (DIR/RESULTS.md), figures (PNG), command (the CLI).
"""
