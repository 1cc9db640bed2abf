"""XLA CPU flags of the fast path, set in XLA_FLAGS before JAX starts its backend."""

import os
import warnings

#: XLA CPU code-generation flags of the CLI, the tests and `configure_xla_cpu` (measured by
#: benchmarks/throughput.py):
#: - 512-bit vectors where the CPU has them (LLVM otherwise stops at 256; the batched closed
#:   loop is 1.3–1.9× faster in float64 with them);
#: - every while loop (the time-stepping `lax.scan`) whose iteration touches < 1 GiB compiled
#:   as one kernel (XLA's small-while-loop hoisting, default threshold 1 KiB): the thunk
#:   runtime otherwise dispatches each of the step's hundreds of fused loops separately, at
#:   0.25–0.85 µs apiece, which bound the B = 64 gradient (3.3× faster with it).
CODEGEN_FLAGS = {
    "xla_cpu_prefer_vector_width": "512",
    "xla_backend_extra_options": f"xla_cpu_small_while_loop_byte_threshold={2**30}",
}


def configure_xla_cpu(one_device_per_core: bool = True):
    """Sets `CODEGEN_FLAGS` and, by default, one XLA CPU device per core (so batched
    commands shard over all of them) in XLA_FLAGS.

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
    if one_device_per_core:
        wanted["xla_force_host_platform_device_count"] = str(os.cpu_count() or 1)
    for name, value in wanted.items():
        if name not in flags:
            flags += f" --{name}={value}"
    os.environ["XLA_FLAGS"] = flags.strip()
