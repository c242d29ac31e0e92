"""Shared test data."""

# every built-in whose law has no controller states (the PID and the super-twisting law have
# them); a list, so that importing the tests derives nothing (test_models checks it)
STATELESS_BUILTINS = (
    "paper_bsmc",
    "paper_bsmc_eq41",
    "paper_bsmc_wrapped",
    "paper_nsmc",
    "paper_nsmc_eq41",
    "pioneer3dx_nsmc",
    "turtlebot3_nsmc",
    "turtlebot3_nsmc_voltage",
)

# the double integrator e1' = e2, e2' = u: the smallest plant a sliding surface makes sense on
DOUBLE_INTEGRATOR_MODEL = {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u"]}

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
