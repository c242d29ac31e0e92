"""``python -m smc_design`` is the ``smc-design`` command."""

import sys

from .cli import main

sys.exit(main())
