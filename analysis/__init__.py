"""What we learn about a law: convergence bounds, metrics, reports, the paper, benchmarks.

May import ``smc_design``; never imports ``codegen``.
"""

__all__: list[str] = []
