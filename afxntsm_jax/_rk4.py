"""Classical 4th-order Runge–Kutta as a diffrax solver (the paper's fixed-step setting).

diffrax ships no classical RK4, so it is defined here from its Butcher tableau,
the way diffrax defines its own explicit Runge–Kutta methods. The embedded
error estimate is RK4 − explicit midpoint (2nd order; k2 is the midpoint stage).
"""

from collections.abc import Callable
from typing import ClassVar

import diffrax
import numpy as np
from diffrax._local_interpolation import ThirdOrderHermitePolynomialInterpolation

_b = np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6])
_rk4_tableau = diffrax.ButcherTableau(
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    b_sol=_b,
    b_error=_b - np.array([0.0, 1.0, 0.0, 0.0]),
    c=np.array([0.5, 0.5, 1.0]),
)


class RK4(diffrax.AbstractERK):
    """Classical RK4: 4 stages, order 4, Hermite dense output."""

    tableau: ClassVar[diffrax.ButcherTableau] = _rk4_tableau
    interpolation_cls: ClassVar[Callable[..., ThirdOrderHermitePolynomialInterpolation]] = (
        ThirdOrderHermitePolynomialInterpolation.from_k
    )

    def order(self, terms):
        return 4
