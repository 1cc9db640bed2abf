"""The fast path: every speed device of the simulator, behind `batch_vmap` (issues 7, 18).

The physics modules are plain `jax.numpy`; a batch of closed loops is made fast here, by
transformations of their traced programs, without changing what they compute:

- `batch_minor_vmap` (`_batch_minor`): the batch on the last axis of every array, so that
  XLA's fused loops run over the batch in SIMD whatever the number of joints;
- `scalarize` (`_scalarize`): a small system's step re-emitted entry by entry (each entry one
  batch vector), for systems of up to `scalarize`'s ``max_ops`` scalar operations;
- `_elementary`: sin, cos, exp and log as vectorisable polynomials, substituted for XLA's own
  by both transformations;
- `configure_xla_cpu` (`_xla`): the XLA CPU code-generation and fusion flags, set before JAX
  starts (`duplicate_fusions_for`: the fusion mode by the arm and its control), and the compilation cache
  kept between processes.

`batch_vmap` is the one entry point of the simulator (`simulate_batch`); ``jax.vmap`` of the
same function is the reference it is tested against (tests/test_fast.py).
"""

import functools
import glob
import os

import jax
import numpy as np

from ._batch_minor import batch_minor_vmap
from ._elementary import exp, log, sincos
from ._scalarize import scalar_op_count, scalarize, split_entries
from ._xla import CODEGEN_FLAGS, configure_xla_cpu, duplicate_fusions_for, scalarize_vmapped

#: Members per device from which `simulate_batch` scalarises the step by default (SimOptions.scalarize):
#: 2.5× faster from 8 members (T = 1 s: 1.7 vs 4.4 ms); at 1 member as fast, at twice the compile time.
SCALARIZE_MIN_BATCH = 8


#: Members per device from which the batch is held batch-minor. Below, XLA's CPU backend unrolls
#: every fused loop over the batch completely (UR5 closed loop: 80–90 s of compilation at 6 or 16
#: members, 12 s at 32), so `jax.vmap` is used instead.
BATCH_MINOR_MIN = 32


@functools.cache
def l2_cache_bytes() -> int | None:
    """The L2 cache of one core in bytes (Linux: sysfs of CPU 0), None where unknown."""
    for level in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*/level"):
        try:
            with open(level) as f:
                if f.read().strip() != "2":
                    continue
            with open(os.path.join(os.path.dirname(level), "size")) as f:
                size = f.read().strip()
            return int(size[:-1]) * {"K": 2**10, "M": 2**20}[size[-1]] if size[-1] in "KM" else int(size)
        except (OSError, ValueError):
            continue
    return None


#: L2 cache bytes per member of a block by the size of a float (`block_per_device`).
BLOCK_L2_BYTES_PER_MEMBER = {8: 4096, 4: 1024}


def block_per_device(n: int, itemsize: int = 8) -> int:
    """Members per device run at once for an n-joint arm: larger chunks run in blocks of this
    size, whose working set stays in the core's cache — about 1024 / n and at most one member per
    `BLOCK_L2_BYTES_PER_MEMBER` of L2, a power of two, at least `BATCH_MINOR_MIN`. Measured, B = 4096
    on two devices: on an AVX-512 machine, the 2-DOF loop 1.4–1.6× faster in blocks of 512 than
    unblocked, the 6-DOF UR5 1.5× faster in blocks of 128 than of 512, 3 links best at 256; on an
    AVX2 machine with 512 KiB of L2 per core, 128 best for every loop (2-DOF AFxNTSM 3.5e6 against
    3.0e6 at 512, AFONTSM 1.4–1.7e6 against 7.5e5, the UR5 and 6 planar links as at 64 and above 256;
    in float32 the 2-DOF loop best at 512: 1.07e7 against 8.0e6 at 256 and 7.0–9.5e6 at 128)."""
    size, l2 = 1024 / max(n, 1), l2_cache_bytes()
    if l2:
        size = min(size, l2 / BLOCK_L2_BYTES_PER_MEMBER[8 if itemsize >= 8 else 4])
    return max(BATCH_MINOR_MIN, 2 ** int(np.log2(size)))


def member_chunk(n: int) -> int:
    """Members of an n-joint closed loop vmapped at once in the batch-major (`jax.vmap`) programs
    of the tuning objective: larger batches run in chunks of this size (`jax.lax.map`), whose working
    set stays in the core's cache — about 576 / n², a power of two, at least 8. Measured (T = 2 s):
    the UR5's gradient of 32 members takes 6.3 s as one vmap and 2.2 s in chunks of 16 (16 members:
    1.08 s), its forward 45 against 14 ms per trajectory; the 2-DOF arm's gradient of 32 and 64
    members is 12–17 % slower in chunks of 16 or 32 than whole."""
    return max(8, 2 ** int(np.log2(576 / max(n, 1) ** 2)))


#: Members per device from which the batch-minor program is compiled without YNNPACK fusions
#: (`compiler_options`).
NO_YNN_MIN = 64


def compiler_options(per_device: int) -> dict:
    """XLA options of the compilation of a batch of ``per_device`` members per device (`jax.jit`'s
    ``compiler_options``, so they hold in a plain script too, without `configure_xla_cpu`): the
    512-bit vectors of `CODEGEN_FLAGS` (the README's batch example as a plain script, one device:
    3.6–4.0e6 traj-steps/s with them, 2.6–2.8e6 without); from `NO_YNN_MIN` members no YNNPACK
    fusions, since XLA otherwise hands every small reduction of the batch-minor program (the
    3-vector and 3×3 products of the rigid-body algorithms) to a YNNPACK kernel of its own, between
    which nothing fuses (B = 4096:
    UR5 closed loop 2.3×, 6-link planar 1.5× faster without; the scalarised 2-DOF loops, which have
    no reductions, unchanged). With few members the fused loops are unrolled over the batch instead
    and compile for minutes (UR5 at 32 members: forward 21 s against 7 s, gradient 142 s against 24 s)."""
    vector = {"xla_cpu_prefer_vector_width": int(CODEGEN_FLAGS["xla_cpu_prefer_vector_width"])}
    return {**vector, "xla_cpu_experimental_ynn_fusion_type": ""} if per_device >= NO_YNN_MIN else vector


def batch_vmap(f, in_axes=0, *, per_device: int | None = None):
    """``jax.vmap(f, in_axes)`` as the simulator runs it: batch-minor (`batch_minor_vmap`) when
    each device holds at least `BATCH_MINOR_MIN` members (``per_device``; None: assume so)."""
    if per_device is not None and per_device < BATCH_MINOR_MIN:
        return jax.vmap(f, in_axes)
    return batch_minor_vmap(f, in_axes)


__all__ = ["BATCH_MINOR_MIN", "BLOCK_L2_BYTES_PER_MEMBER", "CODEGEN_FLAGS", "SCALARIZE_MIN_BATCH", "batch_minor_vmap",
           "batch_vmap", "block_per_device", "compiler_options", "configure_xla_cpu", "duplicate_fusions_for", "exp", "l2_cache_bytes", "log",
           "member_chunk", "scalar_op_count", "scalarize", "scalarize_vmapped", "sincos", "split_entries"]
