"""The heading loop's lag identified from a flight (station/lag.py) and --lag-from's input."""
import json
import math

import numpy as np
import pytest

from dscvf_gcs.station.lag import LAG_MIN_SAMPLES, HeadingLagFit, taus_from_run

RATE_HZ = 10.0


def _fly(tau_s, delay_s, seconds=120.0, noise_rad=0.0, roll_rad=0.1, seed=1):
    """A first-order heading loop whose turn follows the course error after a roll-in delay,
    θ̇(t) = (θ_sp − θ)(t − delay)/τ (ArduPlane: nav_roll from the error, the roll after it), sampled at the
    control rate; the setpoint θ + 2.5·u with a turn-rate command that changes every few seconds."""
    rng = np.random.default_rng(seed)
    fit = HeadingLagFit(1, RATE_HZ)
    theta, u, errs = 0.0, 0.0, []
    lag_steps = int(round(delay_s * RATE_HZ))
    for k in range(int(seconds * RATE_HZ)):
        if k % 40 == 0:
            u = float(rng.uniform(-0.25, 0.25))
        sp = theta + 2.5 * u
        errs.append(sp - theta)
        rate = errs[max(k - lag_steps, 0)] / tau_s
        measured = theta + float(rng.normal(0.0, noise_rad))
        fit.add(k / RATE_HZ, np.array([measured]), np.array([sp]), np.array([True]), np.array([roll_rad]),
                np.array([40.0]))
        theta += rate / RATE_HZ
    return fit.fit(0)


@pytest.mark.parametrize("tau_s, delay_s", [(2.5, 0.0), (3.3, 0.3), (1.5, 0.5)])
def test_the_fit_finds_the_loops_time_constant_and_delay(tau_s, delay_s):
    got = _fly(tau_s, delay_s, noise_rad=math.radians(0.3))
    assert got is not None
    # the error is held over the 0.1 s sampling: τ within 5 %, the delay within one control period
    assert got["tau_s"] == pytest.approx(tau_s, rel=0.05), got
    assert abs(got["delay_s"] - delay_s) <= 1.0 / RATE_HZ + 1e-9, got
    assert got["r2"] > 0.9


def test_a_saturated_flight_gives_no_figure():
    # rolled at the limit all along: no step is usable, the bank limit and not the loop would be measured
    assert _fly(2.5, 0.0, roll_rad=math.radians(39.0)) is None


def test_a_short_flight_gives_no_figure():
    assert _fly(2.5, 0.0, seconds=(LAG_MIN_SAMPLES - 1) / RATE_HZ) is None


def test_lag_from_reads_tau_per_sysid_and_refuses_what_is_missing(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"aircraft": [
        {"sysid": 1, "heading_lag": {"tau_s": 3.2, "delay_s": 0.3}}, {"sysid": 2, "heading_lag": None}]}))
    assert taus_from_run(tmp_path, [1]) == {1: 3.2}
    with pytest.raises(ValueError, match="no identified heading_lag.tau_s for sysid 2"):
        taus_from_run(tmp_path, [1, 2])
    with pytest.raises(ValueError, match="cannot read summary.json"):
        taus_from_run(tmp_path / "nothing", [1])
    (tmp_path / "summary.json").write_text(json.dumps({"aircraft": [{"sysid": 1, "heading_lag": {"tau_s": 40}}]}))
    with pytest.raises(ValueError, match="outside"):
        taus_from_run(tmp_path, [1])
