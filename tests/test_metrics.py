"""Metrics of Tables 3-7 on closed-form errors."""
import numpy as np
import pytest

from quadmpc.metrics import parse_windows, tracking_metrics, window_mse


def test_window_mse_closed_form():
    t = np.linspace(0, 20, 4001)
    err = np.column_stack([np.where(t < 10, 1.0, 0.1), np.zeros_like(t), 2 * np.ones_like(t)])
    m = tracking_metrics(t, err, np.zeros_like(err), parse_windows("0-9.99,10-20"))
    np.testing.assert_allclose(m.mse["0-9.99"], [1.0, 0, 4.0])
    np.testing.assert_allclose(m.mse["10-20"], [0.01, 0, 4.0])
    np.testing.assert_allclose(m.max_error, [1.0, 0.0, 2.0])


def test_sine_error_mse_is_half_amplitude_squared():
    t = np.linspace(0, 10, 100001)
    e = np.column_stack([0.3 * np.sin(2 * np.pi * t)] * 3)
    np.testing.assert_allclose(window_mse(t, e, 0, 10), 0.045, rtol=1e-4)


@pytest.mark.parametrize("bad", ["", "a-b", "10-5", "0-10,,", "-1-2"])
def test_bad_windows_name_the_window(bad):
    with pytest.raises(ValueError, match="window"):
        parse_windows(bad)
