"""Gradient-based gain tuning of FxNTSM / AFxNTSM through the simulator, on optax (SPEC §8).

- `GainSpace` (`_bijections`): smooth bijections x ↔ admissible gains;
- `Objective` (`_objective`): mean RMS over a scenario batch + budget penalties,
  failed members masked, robust per-member gradient;
- `Tuner`, `TunerState` (`_tuner`): optax optimiser, pure jitted ``step``;
- `tune`, `TuneConfig` (`_loop`): outer loop with progress, atomic
  checkpoints, exact resume, history, plots and held-out evaluation;
- `cmaes`, `nelder_mead` (`_baseline`): the derivative-free baselines (`cma`, SciPy).
"""

from ._baseline import BASELINES, BaselineResult, cmaes, nelder_mead
from ._bijections import DEFAULT_TUNED, PER_JOINT, RANGES, TUNED, AboveOne, GainSpace, Positive, UnitInterval
from ._loop import (
    CHECKPOINT, case2_problem, derivative_free, flat_gains, Setup, TuneConfig, checkpoint_to_resume,
    read_checkpoint, save_checkpoint, train, tune,
)
from ._objective import (
    OBJECTIVES, TERMS, Objective, Scenarios, Weights, calibrate, cvar, make_objective, member_metrics,
    problem_scenarios, with_gains,
)
from ._tuner import Tuner, TunerState, default_optimizer
