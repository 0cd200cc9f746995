import sys

from repc_companion.cli import main

sys.exit(main())
