"""Tables users analyse: one row per scenario × controller, as a pandas DataFrame and a parquet file.

Columns: ``scenario`` (index in the run), ``controller``, ``status`` (a name of `STATUS`), every
sampled parameter and every `Metrics` field; per-joint values are split into one column per joint
(``rms_1``, ``rms_2``, ``q0_1``, …), Ξ̂ into ``xi_hat_final_1..3``; then the columns of ``constants``
(e.g. the run identity ``run_id``). ``pandas.read_parquet(path).groupby("controller")`` and any
parameter column work directly.
"""

import numpy as np

from ._io import atomic_write
from ._simulate import STATUS


def _columns(prefix, x) -> dict:
    """{column: 1-D array}: ``x`` (B,) as one column, (B, k) as k columns prefix_1 … prefix_k."""
    x = np.asarray(x)
    if x.ndim == 1:
        return {prefix: x}
    x = x.reshape(x.shape[0], -1)
    return {f"{prefix}_{j + 1}": x[:, j] for j in range(x.shape[1])}


def scenario_table(inputs: dict, metrics: dict, status: dict, constants: dict | None = None):
    """A DataFrame with one row per scenario × controller.

    ``inputs``: {parameter: (B, ...)} shared by the controllers; ``metrics``: {controller: `Metrics`
    or {name: (B, ...)}}; ``status``: {controller: (B,) int}; ``constants``: {column: value} for every row.
    """
    import pandas as pd

    frames = []
    for name, m in metrics.items():
        st = np.asarray(status[name])
        cols = {"scenario": np.asarray(inputs.get("index", np.arange(st.size))), "controller": np.full(st.size, name),
                "status": np.asarray(STATUS, dtype=object)[st]}
        for k, v in inputs.items():
            if k != "index":
                cols.update(_columns(k, v))
        for k, v in (m._asdict() if hasattr(m, "_asdict") else m).items():
            cols.update(_columns(k, v))
        frames.append(pd.DataFrame(cols))
    df = pd.concat(frames, ignore_index=True)
    for k, v in (constants or {}).items():
        df[k] = v
    df["controller"] = df["controller"].astype("category")
    return df


def write_parquet(df, path):
    """`atomic_write` of ``df`` as parquet (pyarrow), without the pandas index."""
    atomic_write(path, lambda f: df.to_parquet(f, index=False, engine="pyarrow"))
