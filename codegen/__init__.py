"""C emission from a derived law: printer, jinja2 templates, compile-and-verify, targets.

May import ``smc_design``; never imports ``analysis``.

Examples
--------
>>> import smc_design
>>> from codegen import generate
>>> package = generate(smc_design.load_design("paper_nsmc").derive(), real="float")
>>> package.manifest["references"]
['v_r', 'omega_r', 'v_r_dot', 'omega_r_dot']
"""

from .package import BACKENDS, CPackage, generate, write_package
from .verify import Verification, VerificationError, verify

__all__ = [
    "BACKENDS",
    "CPackage",
    "Verification",
    "VerificationError",
    "generate",
    "verify",
    "write_package",
]
