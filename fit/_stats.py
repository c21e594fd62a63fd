"""Small statistics shared by the diagnosis and its noise model (no scipy at run time)."""

import math


def chi2_sf(x: float, k: float) -> float:
    """P(chi2_k > x): exact for k = 1, 2; Wilson-Hilferty otherwise (|error| < 1e-3 in p for
    k >= 10, which is all the Ljung-Box tests use)."""
    if x <= 0:
        return 1.0
    if k == 1:
        return math.erfc(math.sqrt(x / 2.0))
    if k == 2:
        return math.exp(-x / 2.0)
    z = ((x / k) ** (1.0 / 3.0) - (1.0 - 2.0 / (9.0 * k))) / math.sqrt(2.0 / (9.0 * k))
    return 0.5 * math.erfc(z / math.sqrt(2.0))
