"""C emission from a derived law (printers, templates, compile-and-verify, embedded targets).

Not built yet: it arrives with issue 5. May import ``smc_design``; never imports ``analysis``.
"""

__all__: list[str] = []
