"""afxntsm-jax: a differentiable simulator of robot manipulators under fixed-time
sliding-mode fault-tolerant control (FxNTSM / AFxNTSM), with gain auto-tuning.

float64 is not switched on by importing this package: enable it with
``jax.config.update("jax_enable_x64", True)`` (the CLI does). For the CLI's speed in a script
or notebook, call `configure_xla_cpu()` before the first computation (the XLA CPU flags, one
device per core, and compiled programs kept between processes).
"""

from . import _numerics as numerics
from ._actuation import Actuation, actuation, check_sampling
from ._afontsm import AFONTSM, AFONTSMState
from ._batch import BatchResult, broadcast_system, simulate_batch
from ._bounds import (
    T1, T2, T10, T20, T1_tight, T2_tight, T10_tight, finite_time_settling, fixed_time_bounds,
    lemma1_bound, per_joint_bounds, scalar_settling_time, tight_bound,
)
from ._closed_loop import ClosedLoop, Outputs
from ._controllers import (
    CTC, DEFAULT_XI, NTSM, AbstractController, AbstractFixedTimeSMC, AFxNTSM, ControlOutput, FxNTSM,
    computed_torque,
)
from ._fast import configure_xla_cpu
from ._faults import ActuatorFault, gain_fault, no_fault
from ._io import (
    CorruptFileError, atomic_write, claim_folder, differing_keys, identity_hash, load_arrays, save_arrays, to_jsonable,
    write_json, write_text,
)
from ._tables import scenario_table, write_parquet
from ._urdf import load_urdf
from ._fractional import FractionalOperator
from ._metrics import Metrics
from ._montecarlo import MonteCarloResult, plot_distributions, run_montecarlo, summarize
from ._nlink import PAPER_LINKS, PAPER_MASS_RATIO, NLinkArm, default_links, nlink_plant
from ._nlink_presets import arm_system, nlink_dq0, nlink_q0, nlink_reference, nlink_system
from ._plant import TwoLinkArm, paper_plant
from ._problem import SCHEMA as PROBLEM_SCHEMA, Problem, load_problem, paper_problem
from ._presets import (
    CONTROLLERS, PAPER_DQ0, PAPER_GAINS, PAPER_LAMBDA, PAPER_Q0,
    gain_names, gains, make_controller, paper_system, set_gains,
)
from ._reference import (
    AbstractReference, Disturbance, ExponentialReference, QuinticReference, SinusoidReference, SplineReference,
    paper_reference,
)
from ._scenarios import (
    PARAMETERS as SCENARIO_PARAMETERS, Distribution, ScenarioConfig, load_config as load_scenario_config,
    sample_inputs,
    sample_scenarios, scenario_systems,
)
from ._rigid_body import JointLimits, RigidBodyArm
from ._rk4 import RK4
from ._simulate import STATUS, SimOptions, Solution, Trajectory, cast, rollout, simulate
from ._sliding import FixedTimeSurface
from ._version import __version__

