"""URDF arms: this project against a Pinocchio loop, side by side in one run (issue 17).

    python -m benchmarks.robots [--quick] [--json]

Workload: the shipped problems `examples/robots/ur5.toml` (6 joints) and `panda.toml` (7 joints):
AFxNTSM, torque limits, a joint-2 fault at 2 s, RK4 at dt = 1e-3 s over T = 10 s (``--quick``:
T = 1 s), float64, q0 spread ±0.05 rad around the problem's. Rows (JSON `traj_steps_per_s`):

- ``ours_6dof_B1``, ``ours_6dof_B4096``, ``ours_7dof_B4096``: `simulate_batch` (best of 3 warm calls);
- ``mjx_6dof``: the same closed loop (AFxNTSM on our nominal model, the fault, the torque limits,
  RK4) with MuJoCo MJX as the true plant — `mjx.forward` on the same URDF (MuJoCo's own URDF
  import; joint-limit constraints off, the reference stays inside them; there are no contacts) —
  `jax.vmap` over B = 64 members for 0.1 s (it runs ~5000× slower than ours; the rate is per step);
  null when `mujoco-mjx` is not installed (``pip install -e '.[bench]'``);
- ``pinocchio_6dof_loop``: one trajectory at a time in Python, RK4 stages by Pinocchio's `aba` on
  the true model, the control torque by Pinocchio's `rnea` on the nominal model (a computed-torque
  law, cheaper than AFxNTSM: this favours the loop), over 1 s of simulated time.

Compile times are JAX's trace, lowering and compile events of the first call.
"""

from afxntsm_jax.cli import configure_xla_cpu

configure_xla_cpu(cache=False)  # (compile times measured cold)

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import afxntsm_jax as afx  # noqa: E402

from .throughput import timed  # noqa: E402

ROBOTS = os.path.join(os.path.dirname(__file__), "..", "examples", "robots")


def batch(problem, B, seed=0):
    rng = np.random.default_rng(seed)
    q0 = np.asarray(problem.initial["q0"]) + rng.uniform(-0.05, 0.05, (B, problem.n))
    inputs = afx.sample_inputs(problem.scenarios(), B, 0)
    inputs.update(q0=q0, dq0=np.zeros_like(q0))
    return afx.scenario_systems(inputs, problem.controller["name"], problem.system())


class MJXArm(eqx.Module):
    """A true plant whose forward dynamics is MuJoCo MJX's `mjx.forward` (q̈ = qacc under the
    generalised force τ): the `forward_dynamics` of our arms, all `ClosedLoop` needs of a plant."""

    model: object  # mjx.Model

    @property
    def n(self):
        return self.model.nv

    def forward_dynamics(self, q, dq, tau):
        from mujoco import mjx

        data = mjx.make_data(self.model).replace(qpos=q, qvel=dq, qfrc_applied=tau)
        return mjx.forward(self.model, data).qacc


def mjx_row(problem, B=64, t1=0.1):
    """(traj-steps/s, compile s, max relative RMS gap to our plant) of the closed loop with MJX as
    the true plant, or None without `mujoco-mjx`."""
    try:
        import mujoco
        from mujoco import mjx
    except ImportError:
        return None
    model = mujoco.MjModel.from_xml_path(problem.robot["urdf"])
    model.jnt_limited[:] = 0
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    ours = problem.system()
    theirs = eqx.tree_at(lambda s: s.plant, ours, MJXArm(mjx.put_model(model)))
    opts = problem.options(t1=t1)
    rng = np.random.default_rng(0)
    q0 = jnp.asarray(np.asarray(problem.initial["q0"]) + rng.uniform(-0.05, 0.05, (B, problem.n)))
    run = jax.jit(jax.vmap(lambda s, q, dq: afx.rollout(s, q, dq, opts)[0].rms, (None, 0, 0)))
    first, warm, rms, compiled = timed(lambda: jax.block_until_ready(run(theirs, q0, jnp.zeros_like(q0))), repeat=1)
    ref = run(ours, q0, jnp.zeros_like(q0))
    return B * opts.n_steps / warm, compiled, float(jnp.max(jnp.abs(rms - ref) / ref))


def pinocchio_loop(problem, t1, dt=1e-3):
    """Seconds for one RK4 trajectory of t1 s: `aba` (true model) with `rnea` (nominal) as the law."""
    import pinocchio as pin

    path = problem.robot["urdf"]
    model = pin.buildModelFromUrdf(path)
    nominal = pin.buildModelFromUrdf(path)
    for i in range(1, nominal.njoints):  # the nominal model: masses / 1.25 (the problem's mass_ratio)
        inertia = nominal.inertias[i]
        nominal.inertias[i] = pin.Inertia(inertia.mass / 1.25, inertia.lever, inertia.inertia)
    data, ndata = model.createData(), nominal.createData()
    effort = np.asarray(model.effortLimit)
    qd = np.asarray(problem.reference["offset"])
    Kp, Kd = 36.0, 12.0

    def f(q, v):
        tau = pin.rnea(nominal, ndata, q, v, -Kp * (q - qd) - Kd * v)
        return v, pin.aba(model, data, q, v, np.clip(tau, -effort, effort))

    q, v = np.asarray(problem.initial["q0"], float), np.zeros(problem.n)
    t = time.perf_counter()
    for _ in range(round(t1 / dt)):
        k1 = f(q, v)
        k2 = f(q + dt / 2 * k1[0], v + dt / 2 * k1[1])
        k3 = f(q + dt / 2 * k2[0], v + dt / 2 * k2[1])
        k4 = f(q + dt * k3[0], v + dt * k3[1])
        q = q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="T = 1 s instead of 10 s")
    ap.add_argument("--batch", type=int, default=4096, help="the large batch B (default 4096)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    t1 = 1.0 if args.quick else 10.0
    sps, compile_s = {}, {}
    problems = {6: afx.load_problem(os.path.join(ROBOTS, "ur5.toml")),
                7: afx.load_problem(os.path.join(ROBOTS, "panda.toml"))}
    big = args.batch
    for n, B in ((6, 1), (6, big), (7, big)):
        p = problems[n]
        opts = p.options(t1=t1)
        system, q0, dq0 = batch(p, B)
        first, warm, res, compiled = timed(lambda: afx.simulate_batch(system, q0, dq0, opts, system_axis=0,
                                                                      chunk_size=B), repeat=2 if B > 1 else 5)
        key = f"ours_{n}dof_B{B}"
        sps[key], compile_s[key] = B * opts.n_steps / warm, compiled
        print(f"{key}: compile {compiled:.1f} s, warm {warm:.3f} s, {sps[key]:.3g} traj-steps/s, "
              f"{int(np.sum(res.status == 0))}/{B} ok", file=sys.stderr)
    mjx = mjx_row(problems[6])
    if mjx is None:
        sps["mjx_6dof"] = None
        print("mjx: mujoco-mjx not installed (pip install -e '.[bench]')", file=sys.stderr)
    else:
        sps["mjx_6dof"], compile_s["mjx_6dof"], gap = mjx
        print(f"mjx_6dof: compile {compile_s['mjx_6dof']:.1f} s, {sps['mjx_6dof']:.3g} traj-steps/s; RMS vs ours "
              f"(same loop, our plant) within {gap:.1e} relative", file=sys.stderr)
    pin_s = pinocchio_loop(problems[6], 1.0)
    sps["pinocchio_6dof_loop"] = 1000 / pin_s
    print(f"pinocchio loop: {pin_s:.2f} s for 1000 steps", file=sys.stderr)
    out = {"t_final": t1, "dt": 1e-3, "traj_steps_per_s": sps, "compile_s": compile_s,
           f"ratio_ours_6dof_B{big}_vs_pinocchio_loop": sps[f"ours_6dof_B{big}"] / sps["pinocchio_6dof_loop"]}
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        print()
        return
    print("| row | traj-steps/s | compile (s) |\n|---|---|---|")
    for k, v in sps.items():
        print(f"| {k} | {'—' if v is None else f'{v:.3g}'} | {compile_s.get(k, float('nan')):.1f} |")
    print(f"\nours (6 DOF, B = {big}) / Pinocchio loop: {out[f'ratio_ours_6dof_B{big}_vs_pinocchio_loop']:.2f}")


if __name__ == "__main__":
    main()
