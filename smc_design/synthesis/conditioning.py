"""How close the decoupling matrix G is to singular, in the design's own units.

A threshold on |det G| alone depends on units: the same attitude loop has det G = 14872
cos(phi) with inertias in kg m^2 and 1.5e-9 cos(phi) for a body a million times heavier, so an
absolute "near-singular below 1e-6" refuses the second everywhere. The scale used here is the
product over G's rows of each row's typical size (the largest |G_ij| of the row, at its 75th
percentile over the points where the law is used). It changes with the units of the surfaces
and inputs exactly as det G does, and a row that vanishes somewhere (cos(alpha) -> 0) still
shows up as a small ratio there: by Hadamard's inequality, |det G| / prod_i max_j |G_ij| is at
most m^(m/2) for m inputs, so a ratio far below 1 means the rows are nearly dependent or one
of them has nearly lost its authority.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ROW_PERCENTILE", "determinant_scale", "relative_determinant"]

ROW_PERCENTILE = 75


def determinant_scale(gain: np.ndarray) -> float:
    """The typical size of det G: the product of G's typical row sizes.

    Parameters
    ----------
    gain
        G at many points, shape (m, m, points).

    Returns
    -------
    float
        A positive number, or 0 when a row of G vanishes at every finite point (no authority).

    Examples
    --------
    >>> phi = np.linspace(-1.5, 1.5, 101)
    >>> gain = np.array([[np.full(101, 122.0), np.zeros(101)], [np.zeros(101), 122 * np.cos(phi)]])
    >>> round(determinant_scale(gain))  # 122 * 122 * cos at the 75th percentile
    13766
    """
    m = gain.shape[0]
    rows = np.abs(gain).max(axis=1)  # (m, points)
    finite = np.all(np.isfinite(rows), axis=0)
    if not finite.any():
        return 0.0
    typical = np.percentile(rows[:, finite], ROW_PERCENTILE, axis=1)
    largest = rows[:, finite].max(axis=1)
    # a row that is zero at most points but not all still has a size
    typical = np.where(typical > 0, typical, largest)
    return float(np.prod(typical)) if m else 1.0


def relative_determinant(det: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """|det G| over its typical size (`determinant_scale`) at every point; inf where the scale
    is 0 and det G is not, 0 where both are.

    Examples
    --------
    >>> gain = np.array([[[2.0, 2.0]]])  # one input, G = 2
    >>> relative_determinant(np.array([2.0, 0.0]), gain).tolist()
    [1.0, 0.0]
    """
    scale = determinant_scale(gain)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(det) / scale if scale > 0 else np.where(np.abs(det) > 0, np.inf, 0.0)
    return np.asarray(ratio, dtype=float)
