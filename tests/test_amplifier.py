"""The amplifier model: gain arithmetic and the voltage, current and slew limits of a capacitive drive."""

from __future__ import annotations

import math

import pytest

from labrig.drivers.amplifier import Amplifier, KrohnHite7602M
from labrig.drivers.errors import DriverError, LimitExceeded


@pytest.fixture
def amp() -> KrohnHite7602M:
    return KrohnHite7602M(gain_v_per_v=20.0, max_output_v_peak=200.0, max_current_a_peak=0.5,
                          input_impedance_ohm=math.inf, slew_v_per_us=60.0)


def test_is_an_amplifier_without_remote_interface(amp):
    assert isinstance(amp, Amplifier) and amp.has_remote_interface is False
    assert "no remote interface" in amp.describe()


def test_generator_vpp_is_twice_the_peak_over_the_gain(amp):
    assert amp.generator_vpp_for(75.0) == pytest.approx(7.5)
    assert amp.output_peak_v_for(7.5) == pytest.approx(75.0)
    assert KrohnHite7602M(50.0, 400.0, 1.0, 1e6).generator_vpp_for(75.0) == pytest.approx(3.0)


def test_a_drive_within_ratings_passes(amp):
    amp.check_drive(100e3, 75.0, 10e-9)  # 0.47 A, 47 V/µs


def test_output_voltage_limit(amp):
    with pytest.raises(LimitExceeded, match="output 250 V peak exceeds its 200 V peak rating"):
        amp.check_drive(10e3, 250.0, 1e-9)


def test_current_limit_uses_two_pi_f_c_v(amp):
    with pytest.raises(LimitExceeded) as caught:
        amp.check_drive(100e3, 75.0, 20e-9)  # 2π·1e5·2e-8·75 = 0.942 A
    message = str(caught.value)
    assert "0.942 A peak" in message and "0.5 A peak rating" in message and "lower the voltage" in message
    assert "\n" not in message


def test_slew_limit_uses_two_pi_f_v():
    amp = KrohnHite7602M(20.0, 200.0, 10.0, math.inf, slew_v_per_us=40.0)
    with pytest.raises(LimitExceeded, match="47.1 V/µs .* above its 40 V/µs slew rate"):
        amp.check_drive(100e3, 75.0, 1e-9)
    amp.check_drive(80e3, 75.0, 1e-9)  # 37.7 V/µs


def test_no_slew_rating_means_no_slew_check():
    KrohnHite7602M(20.0, 200.0, 10.0, math.inf).check_drive(1e6, 150.0, 1e-12)


@pytest.mark.parametrize("args", [
    (0.0, 200.0, 0.5, math.inf), (20.0, -1.0, 0.5, math.inf), (20.0, 200.0, math.nan, math.inf),
    (20.0, 200.0, 0.5, 0.0), (20.0, 200.0, 0.5, math.inf, 0.0),
])
def test_bad_ratings_are_refused(args):
    with pytest.raises(DriverError, match="bench file|input resistance"):
        KrohnHite7602M(*args)


@pytest.mark.parametrize("freq, peak, cap", [(0.0, 75.0, 1e-9), (1e4, -1.0, 1e-9), (1e4, 75.0, math.nan)])
def test_bad_drive_values_are_refused(amp, freq, peak, cap):
    with pytest.raises(LimitExceeded):
        amp.check_drive(freq, peak, cap)


def test_describe_lists_the_ratings(amp):
    text = amp.describe()
    assert "gain 20 V/V" in text and "200 V peak" in text and "0.5 A peak" in text and "high-Z" in text
    assert "60 V/µs" in text
