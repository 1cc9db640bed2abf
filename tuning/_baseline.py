"""Derivative-free baselines on the same objective and budget (SPEC §8, §13), from maintained libraries.

- `nelder_mead`: SciPy's Nelder–Mead with the dimension-adaptive coefficients of Gao & Han
  (2012) (``adaptive=True``), one point per evaluation;
- `cmaes`: CMA-ES (Hansen's `cma`), ask/tell, one population per call of ``f_population``.

Both run in the unconstrained coordinates x (every trial point is admissible) from the same
start and stop at a budget of evaluations (one evaluation of J simulates the whole training batch:
B trajectories) or of seconds, whichever comes first. Non-finite values count as +inf.
"""

import time
from typing import NamedTuple

import numpy as np

#: The derivative-free baselines, by their command-line names.
BASELINES = ("cmaes", "nelder-mead")


class BaselineResult(NamedTuple):
    x: np.ndarray  # (P,) best point found
    value: float  # J at x
    n_evaluations: int
    history: list  # best J after each evaluation
    seconds: list  # wall time after each evaluation, s


class _Budget(Exception):
    pass


class _Record:
    """Best-so-far bookkeeping under a budget of evaluations and seconds."""

    def __init__(self, max_evaluations, max_seconds):
        if max_evaluations < 1:
            raise ValueError(f"max_evaluations must be >= 1, got {max_evaluations}")
        self.max_evaluations, self.max_seconds = max_evaluations, max_seconds
        self.best, self.x, self.history, self.seconds = np.inf, None, [], []
        self.t0 = time.perf_counter()

    def left(self) -> int:
        """Evaluations left (0 once the time is up)."""
        if time.perf_counter() - self.t0 >= self.max_seconds:
            return 0
        return self.max_evaluations - len(self.history)

    def add(self, xs, values) -> np.ndarray:
        values = np.where(np.isfinite(values), values, np.inf)
        t = time.perf_counter() - self.t0
        for x, v in zip(xs, values):
            if v < self.best:
                self.best, self.x = float(v), np.array(x, dtype=float)
            self.history.append(self.best)
            self.seconds.append(t)
        return values

    def result(self, x0) -> BaselineResult:
        x = np.asarray(x0, float) if self.x is None else self.x
        return BaselineResult(x, self.best, len(self.history), self.history, self.seconds)


def nelder_mead(f, x0, *, max_evaluations: int, step: float = 0.5, max_seconds: float = np.inf) -> BaselineResult:
    """Minimises f: R^P → R from x0 with at most ``max_evaluations`` calls (and ``max_seconds``).

    The initial simplex is x0 and x0 + step·e_i; no convergence tolerance stops it early.
    """
    from scipy.optimize import minimize

    x0 = np.asarray(x0, dtype=float)
    rec = _Record(max_evaluations, max_seconds)

    def F(x):
        if rec.left() <= 0:
            raise _Budget
        return float(rec.add([x], np.asarray([float(f(x))]))[0])

    simplex = np.vstack([x0, x0 + step * np.eye(x0.size)])
    try:
        minimize(F, x0, method="Nelder-Mead", options=dict(
            adaptive=True, initial_simplex=simplex, maxfev=max_evaluations, maxiter=10 * max_evaluations + 10,
            xatol=0.0, fatol=0.0))
    except _Budget:
        pass
    return rec.result(x0)


def cmaes(f_population, x0, *, max_evaluations: int, sigma0: float = 0.5, popsize: int | None = None,
          seed: int = 0, max_seconds: float = np.inf) -> BaselineResult:
    """Minimises f from x0 by CMA-ES: ``f_population`` maps λ points (λ, P) to their values (λ,).

    Default population λ = 4 + ⌊3 ln P⌋ (Hansen's); whole generations only, so at most
    ``max_evaluations`` evaluations (the last generation that fits); ``sigma0`` the initial step in x.
    """
    import cma

    x0 = np.asarray(x0, dtype=float)
    rec = _Record(max_evaluations, max_seconds)
    opts = dict(seed=seed + 1, verbose=-9, tolx=0, tolfun=0, tolflatfitness=10**9, tolstagnation=10**9)
    if popsize is not None:
        opts["popsize"] = popsize
    es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
    while rec.left() >= es.popsize:
        xs = es.ask()
        values = rec.add(xs, np.asarray(f_population(np.asarray(xs)), dtype=float))
        es.tell(xs, np.where(np.isfinite(values), values, np.finfo(float).max).tolist())
    return rec.result(x0)
