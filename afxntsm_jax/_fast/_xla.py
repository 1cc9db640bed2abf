"""XLA CPU flags of the fast path, set in XLA_FLAGS before JAX starts its backend, and the
compilation cache kept between processes."""

import os
import warnings

#: XLA CPU code-generation flags of the CLI, the tests and `configure_xla_cpu` (measured by
#: benchmarks/throughput.py):
#: - 512-bit vectors where the CPU has them (LLVM otherwise stops at 256; the batched closed
#:   loop is 1.3–1.9× faster in float64 with them);
#: - every while loop (the time-stepping `lax.scan`) whose iteration touches < 1 GiB compiled
#:   as one kernel (XLA's small-while-loop hoisting, default threshold 1 KiB): the thunk
#:   runtime otherwise dispatches each of the step's hundreds of fused loops separately, at
#:   0.25–0.85 µs apiece, which bound the B = 64 gradient (3.3× faster with it);
#: - LLVM's loop vectorizer interleaving every vectorised loop as far as the registers allow (its
#:   cost model's register bound; by default only loops cheaper than 20, `-small-loop-cost`, an LLVM
#:   option that XLA passes on, process-wide): a fused loop over the members then runs two or more
#:   independent chains of vector operations, where one chain of a long fusion (a polynomial
#:   kernel) kept the core waiting on its latency. Session 31, AVX2, B = 4096, two processes, one
#:   per setting, called alternately (ABBA, 8–10 calls each, median ratios): 6 planar links 1.025×
#:   at a cost bound of 500 and as fast as two vectors forced at 100 000, 2-DOF AFxNTSM 1.065×
#:   (no duplication), AFONTSM 1.04× (no duplication); two vectors forced everywhere
#:   (`-force-vector-interleave=2`): 6 planar links 1.04× faster than the bound of 500, 2-DOF
#:   AFxNTSM 1.10×, but AFONTSM 0.91× (registers spilled); four: 6 planar links 0.74–0.97×.
CODEGEN_FLAGS = {
    "xla_cpu_prefer_vector_width": "512",
    "xla_backend_extra_options": f"xla_cpu_small_while_loop_byte_threshold={2**30},-small-loop-cost=100000",
}

#: `configure_xla_cpu(duplicate_fusions=False)`: XLA's loop fusion without copying a producer into
#: each of its consumers. XLA CPU fuses that way when multi-output fusion is on
#: (`CpuInstructionFusion(may_duplicate=false)`); its own multi-output pass (`cpu_multi_output_fusion`)
#: is then disabled, since it merges the in-place updates of a loop's stacked outputs (the per-step
#: residuals of a gradient) into one fusion that copies every stack whole at every step (a scan of
#: 4000 steps with 3 stacked outputs: 446 ms with the pass, 6.8 ms without, 11.7 ms with duplication).
#: Up to session 20 the pass was named wrongly here ("multi_output_fusion") and so stayed on.
#: Measured on the AVX2 machine (session 21): the 2-DOF loops faster without duplication (B = 4096:
#: AFxNTSM 1.11×, AFONTSM 1.32×; the B = 64 gradient 1.7×, a step of `afxntsm tune --case paper2`
#: 2.6×), but 6 planar links 0.65× and the UR5's compilation unbounded (over 10 min): for the
#: paper's scalarised 2-DOF loops only (`duplicate_fusions_for`, the CLI's choice).
#: The mode also compiles without LLVM's loop unrolling (`xla_cpu_disable_loop_unrolling`): the
#: scalarised programs' fused loops are SIMD loops over the members that unrolling only lengthens
#: (session 28, 3 alternated process pairs, medians: 2-DOF forward compile 7.9 → 5.4 s, AFONTSM's
#: 13.6 → 8.1 s, the B = 64 gradient's 19.5 → 10.7 s; warm the same or faster), while the array
#: programs of larger arms need it (6 planar links 0.65×, the UR5 0.3×) and so does a batch-major
#: `jax.vmap` of the array program (the tuner's step 1.26× slower; `scalarize_vmapped`).
NO_DUPLICATION_EXTRA_OPTIONS = "xla_cpu_use_multi_output_fusion=true,xla_cpu_disable_loop_unrolling=true"
NO_DUPLICATION_FLAGS = {"xla_disable_hlo_passes": "cpu_multi_output_fusion"}


def duplicate_fusions_for(model: str | None, digital: bool = False) -> bool:
    """The fusion mode for a process that simulates arms of [robot] ``model`` (None: unknown), under
    ``digital`` control (a sample period or measurement noise): without duplication (False) for the
    paper's closed-form 2-DOF arm under a continuous law, whose step `scalarize` re-emits entry by
    entry as SIMD loops over the members; with it (True) otherwise: the array programs (larger arms;
    a digital law's integer clock: the 2-DOF realistic problem's Monte Carlo 0.89× without) and the
    scalarised recursions of the rigid-body arms, whose loops over links LLVM's unrolling serves
    (session 29, B = 4096, 2 planar links: 4.7e6 traj-steps/s with duplication, 3.6e6 without
    duplication or unrolling, 5.2e6 without duplication but unrolled, at 22 s of compilation)."""
    return model != "paper2dof" or digital


def scalarize_vmapped() -> bool | None:
    """`SimOptions.scalarize` for a batch-major `jax.vmap` of rollouts (the tuning objective's): True in a
    process configured without fusion duplication (the paper arm's mode, `configure_xla_cpu`), whose
    scalarised programs compile and run faster (`afxntsm tune --case paper2 --baselines none`: 0.043 s
    per step against 0.126 s for the array program, 300 steps 57 s wall against 72 s); None (the array
    program) otherwise (with LLVM's loop unrolling the scalarised objective compiled for so long that
    `tune --steps 60` took 79 s against 36 s)."""
    return True if NO_DUPLICATION_EXTRA_OPTIONS in os.environ.get("XLA_FLAGS", "") else None


#: Most bytes the compilation cache (`cache_dir`) holds; the least recently used programs go first.
CACHE_MAX_BYTES = 2**30


def cache_dir() -> str | None:
    """The folder of `configure_xla_cpu`'s compilation cache: AFXNTSM_CACHE_DIR where set (empty:
    no cache), else $XDG_CACHE_HOME/afxntsm/xla (default ~/.cache/afxntsm/xla)."""
    path = os.environ.get("AFXNTSM_CACHE_DIR")
    if path is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = os.path.join(base, "afxntsm", "xla")
    return path or None


def _use_cache(path: str) -> None:
    """JAX's persistent compilation cache in ``path`` (unless JAX's own setting names one), for
    every program that takes XLA a second or more to compile, bounded by `CACHE_MAX_BYTES`; with
    a warning and no cache where the folder cannot be made."""
    import jax

    if jax.config.jax_compilation_cache_dir is not None:
        return
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        warnings.warn(f"no compilation cache: cannot make {path} ({err.strerror})", stacklevel=3)
        return
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)


def configure_xla_cpu(one_device_per_core: bool = True, duplicate_fusions: bool | None = None, cache: bool = True):
    """Sets `CODEGEN_FLAGS` and, by default, one XLA CPU device per core (so batched
    commands shard over all of them) in XLA_FLAGS. ``cache`` (default): compiled programs kept
    in `cache_dir()` between processes (JAX's persistent compilation cache), so that a second run
    of the same study skips XLA's compilation (the README's batch example: first call 6.6 → 3.0 s).
    ``duplicate_fusions=False``: XLA's fusion without duplication and loops without LLVM's unrolling
    (`NO_DUPLICATION_EXTRA_OPTIONS`), for a process that simulates the paper's 2-DOF arm under
    continuous control only (forward 1.1–1.3×, gradients 1.7–2.6× faster), never for rigid-body arms
    or digital control (`duplicate_fusions_for`: the CLI chooses by the problem). None (default):
    the environment's AFXNTSM_DUPLICATE_FUSIONS (0 or 1) where set, else True.

    Must run before JAX starts its backend (before the first computation; importing jax or
    afxntsm_jax is fine): later, it warns that the flags take effect only in a new process.
    Leaves any flag already in XLA_FLAGS alone.
    """
    from jax._src import xla_bridge  # (private: tests/test_fast.py names it)

    if xla_bridge.backends_are_initialized():
        warnings.warn("configure_xla_cpu() was called after JAX started its backend: the XLA flags take "
                      "effect only in a new process (call it first in a script or notebook)", stacklevel=2)
    flags = os.environ.get("XLA_FLAGS", "")
    wanted = dict(CODEGEN_FLAGS)
    if duplicate_fusions is None:
        duplicate_fusions = os.environ.get("AFXNTSM_DUPLICATE_FUSIONS", "1") != "0"
    if not duplicate_fusions:
        wanted["xla_backend_extra_options"] += "," + NO_DUPLICATION_EXTRA_OPTIONS
        wanted.update(NO_DUPLICATION_FLAGS)
    if one_device_per_core:
        wanted["xla_force_host_platform_device_count"] = str(os.cpu_count() or 1)
    for name, value in wanted.items():
        if name not in flags:
            flags += f" --{name}={value}"
    os.environ["XLA_FLAGS"] = flags.strip()
    path = cache_dir()
    if cache and path:
        _use_cache(path)
