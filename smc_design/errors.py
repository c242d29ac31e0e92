"""The one exception type a user of the design core has to know about."""

from __future__ import annotations

__all__ = ["DesignError"]


class DesignError(ValueError):
    """A design file, expression or argument that the toolkit refuses.

    The message is one line that starts with the offending field, for example
    ``surfaces[1].reaching.power[0]: 9/5 is not in (0, 1)``.

    Parameters
    ----------
    field
        Dotted path of the offending field (``""`` when the whole input is at fault).
    message
        What is wrong, in one line.

    Examples
    --------
    >>> err = DesignError("parameters.k1", "must be a finite number")
    >>> str(err)
    'parameters.k1: must be a finite number'
    >>> err.field
    'parameters.k1'
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.reason = " ".join(str(message).split())
        super().__init__(f"{field}: {self.reason}" if field else self.reason)
