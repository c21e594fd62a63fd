"""Smoothed sign, step and stop (ramp) functions with an explicit width.

Coulomb friction and one-sided contact are discontinuous; gradients through a solve need
them smooth. Each function takes a `width` in the units of its argument: the sharp form is
recovered as `width -> 0` (sharpness = 1 / width), with error at most `width` (sign, step)
or `width / 2` (ramp) away from the origin. Algebraic forms are used rather than tanh so
the tails approach the sharp form polynomially and never underflow to exact zeros that
would kill gradients.
"""

import jax.numpy as jnp

from ._custom_types import ArrayLike


def smooth_sign(x: ArrayLike, width: ArrayLike) -> ArrayLike:
    """x / sqrt(x^2 + width^2): odd, slope 1/width at 0, -> sign(x) as width -> 0."""
    return x / jnp.sqrt(x * x + width * width)


def smooth_step(x: ArrayLike, width: ArrayLike) -> ArrayLike:
    """(1 + smooth_sign(x, width)) / 2: -> Heaviside step as width -> 0."""
    return 0.5 * (1.0 + smooth_sign(x, width))


def smooth_ramp(x: ArrayLike, width: ArrayLike) -> ArrayLike:
    """(x + sqrt(x^2 + width^2)) / 2: a smoothed max(x, 0), the stop (penetration) law.

    Its derivative is `smooth_step(x, width)`; it exceeds max(x, 0) by at most width / 2.
    """
    return 0.5 * (x + jnp.sqrt(x * x + width * width))
