"""Shared test data."""

import smc_design

# every built-in whose law has no controller states (the PID baseline has them)
STATELESS_BUILTINS = tuple(n for n in smc_design.BUILTIN_DESIGNS if n != "paper_pid")
