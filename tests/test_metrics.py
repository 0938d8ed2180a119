"""Metrics on hand-worked signals."""

import jax.numpy as jnp
import numpy as np

from ccdt_jax._metrics import nan_norm, settling_time, tail_max


def test_tail_max_takes_only_the_tail():
    ts = jnp.linspace(0.0, 3.0, 7)  # 0, .5, 1, 1.5, 2, 2.5, 3
    values = jnp.array([[9.0, 1.0], [8.0, 1.0], [7.0, 1.0], [0.1, 2.0], [0.3, 0.5],
                        [0.2, 0.4], [0.25, 0.3]])
    np.testing.assert_array_equal(tail_max(values, ts, 2.0), [0.3, 0.5])
    np.testing.assert_array_equal(tail_max(values, ts, 0.0), [9.0, 2.0])


def test_settling_time_is_the_first_time_it_stays_below():
    ts = jnp.arange(6.0)
    assert float(settling_time(jnp.array([5.0, 2.0, 0.5, 2.0, 0.1, 0.05]), ts, 1.0)) == 4.0
    assert float(settling_time(jnp.array([0.5, 0.2, 0.1, 0, 0, 0]), ts, 1.0)) == 0.0
    assert float(settling_time(jnp.array([0.5, 0.2, 0.1, 0, 0, 3.0]), ts, 1.0)) == np.inf


def test_nan_norm_ignores_padding():
    x = jnp.array([[3.0, 4.0, jnp.nan], [1.0, jnp.nan, jnp.nan]])
    np.testing.assert_allclose(nan_norm(x), [5.0, 1.0])
