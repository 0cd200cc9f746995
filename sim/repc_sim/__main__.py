"""``python -m repc_sim`` = ``repc-sim``."""

import sys

from repc_sim.cli import main

sys.exit(main())
