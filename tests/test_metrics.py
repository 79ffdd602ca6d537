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


def test_a_window_needs_two_samples_of_the_flight():
    """A window holding fewer than two samples has no MSE (None); with two it is their mean."""
    t = np.array([0.0, 0.005, 0.010])
    err = np.array([[1.0, 2.0, 3.0], [3.0, 0.0, 1.0], [5.0, 5.0, 5.0]])
    assert window_mse(t[:1], err[:1], 0.0, 1.0) is None            # lost at 0.005 s: one sample
    assert window_mse(t, err, 1.0, 2.0) is None                     # not reached
    assert window_mse(t, err, 0.010, 1.0) is None                   # only the sample at its start
    np.testing.assert_array_equal(window_mse(t, err, 0.0, 0.005), [5.0, 2.0, 5.0])   # (1+9)/2, (4+0)/2, (9+1)/2
    m = tracking_metrics(t[:1], err[:1], np.zeros((1, 3)), parse_windows("0-1,1-2"))
    assert m.mse == {"0-1": None, "1-2": None}
    np.testing.assert_array_equal(m.rmse, [1.0, 2.0, 3.0])


def test_a_flight_without_samples_has_nan_errors_and_no_window_mse():
    m = tracking_metrics(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), parse_windows("0-1"))
    assert m.mse == {"0-1": None}
    assert np.isnan(m.rmse).all() and np.isnan(m.max_error).all() and m.rmse.shape == (3,)
