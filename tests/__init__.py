"""Shared test data."""

import smc_design

# every built-in whose law has no controller states (the PID and the super-twisting law have them)
STATELESS_BUILTINS = tuple(
    n
    for n in smc_design.BUILTIN_DESIGNS
    if not smc_design.load_design(n).derive().controller_states
)

# a robot in polar coordinates (distance rho, bearing alpha): det G = cos(alpha), and the model
# divides by rho
POLAR = {
    "name": "polar",
    "model": {
        "states": ["rho", "alpha"],
        "inputs": ["v", "w"],
        "dynamics": ["-v*cos(alpha)", "-w + v*sin(alpha)/rho"],
    },
    "parameters": {"k": 2.0},
    "surfaces": [
        {"expr": "rho", "reaching": {"law": "exponential", "k": "k", "q": 1.5}},
        {"expr": "alpha", "reaching": {"law": "power_rate", "k": 3, "power": "1/2"}},
    ],
}
