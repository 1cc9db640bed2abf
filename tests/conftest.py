"""Test configuration: float64 on (as diffrax/equinox tests do), shared helpers."""

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)


def assert_allclose(actual, desired, *, rtol, atol, err_msg=""):
    """np.testing.assert_allclose with tolerances that must be stated."""
    np.testing.assert_allclose(np.asarray(actual), np.asarray(desired), rtol=rtol, atol=atol, err_msg=err_msg)
