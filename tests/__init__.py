"""Shared test data."""

import smc_design

# every built-in whose law has no controller states (the PID and the super-twisting law have them)
STATELESS_BUILTINS = tuple(
    n
    for n in smc_design.BUILTIN_DESIGNS
    if not smc_design.load_design(n).derive().controller_states
)
