"""Derivative-free baseline: Nelder–Mead on the same objective, same simulation budget (SPEC §8).

Runs in the unconstrained coordinates x (so every trial point is admissible),
with the dimension-adaptive coefficients of Gao & Han (2012): reflection 1,
expansion 1 + 2/P, contraction 3/4 − 1/(2P), shrink 1 − 1/P for P parameters.
Each evaluation of J simulates the whole batch (B trajectories), so a budget of
N simulated trajectories allows ⌊N / B⌋ evaluations.
"""

from typing import NamedTuple

import numpy as np


class BaselineResult(NamedTuple):
    x: np.ndarray  # (P,) best point found
    value: float  # J at x
    n_evaluations: int
    history: list  # best J after each evaluation


def nelder_mead(f, x0, *, max_evaluations: int, step: float = 0.5) -> BaselineResult:
    """Minimises f: R^P → R from x0 with at most ``max_evaluations`` calls.

    The initial simplex is x0 and x0 + step·e_i. Non-finite values count as +inf.
    """
    x0 = np.asarray(x0, dtype=float)
    P = x0.size
    if max_evaluations < 1:
        raise ValueError(f"max_evaluations must be >= 1, got {max_evaluations}")
    alpha, beta, gamma, delta = 1.0, 1 + 2 / P, 0.75 - 1 / (2 * P), 1 - 1 / P
    history, best = [], [np.inf, x0]

    class _Budget(Exception):
        pass

    def F(x):
        if len(history) >= max_evaluations:
            raise _Budget
        v = float(f(x))
        v = v if np.isfinite(v) else np.inf
        if v < best[0]:
            best[0], best[1] = v, x.copy()
        history.append(best[0])
        return v

    try:
        simplex = [x0] + [x0 + step * np.eye(P)[i] for i in range(P)]
        values = [F(x) for x in simplex]
        while True:
            order = np.argsort(values, kind="stable")
            simplex = [simplex[i] for i in order]
            values = [values[i] for i in order]
            centroid = np.mean(simplex[:-1], axis=0)
            xr = centroid + alpha * (centroid - simplex[-1])
            fr = F(xr)
            if fr < values[0]:
                xe = centroid + beta * (xr - centroid)
                fe = F(xe)
                simplex[-1], values[-1] = (xe, fe) if fe < fr else (xr, fr)
            elif fr < values[-2]:
                simplex[-1], values[-1] = xr, fr
            else:
                outside = fr < values[-1]
                xc = centroid + gamma * ((xr if outside else simplex[-1]) - centroid)
                fc = F(xc)
                if fc < min(fr, values[-1]):
                    simplex[-1], values[-1] = xc, fc
                else:
                    for i in range(1, P + 1):
                        simplex[i] = simplex[0] + delta * (simplex[i] - simplex[0])
                        values[i] = F(simplex[i])
    except _Budget:
        pass
    return BaselineResult(best[1], best[0], len(history), history)
