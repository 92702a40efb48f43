"""AttitudeController: eq. 6 corrected (E6) on a rigid body with a 20 ms torque lag."""

from __future__ import annotations

import math

import pytest

from controllers.attitude import AttitudeController, AttitudeGains
from controllers.model import NominalModel
from controllers.pid import PidGains
from controllers.types import StateEstimate

M = NominalModel()
LIMITS = (M.max_torque_roll_nm, M.max_torque_pitch_nm, M.yaw_torque_limit_nm)


def _ctrl(gains: AttitudeGains | None = None) -> AttitudeController:
    return AttitudeController(gains or AttitudeGains.default(), M.jxx_kg_m2, M.jyy_kg_m2, M.jzz_kg_m2)


def test_gain_validation():
    with pytest.raises(ValueError, match="max_tilt_rad"):
        AttitudeGains(max_tilt_rad=math.pi / 2)
    with pytest.raises(ValueError, match="yaw_rate_kp"):
        AttitudeGains(yaw_rate_kp=0.0)
    with pytest.raises(ValueError, match="yaw_rate_ki"):
        AttitudeGains(yaw_rate_ki=math.nan)
    with pytest.raises(ValueError, match="roll"):
        AttitudeGains(roll=(1, 2, 3))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="jxx"):
        AttitudeController(AttitudeGains.default(), 0.0, 1.0, 1.0)


def test_signs_frd():
    c = _ctrl()
    tx, ty, tz = c.update(0.1, 0.0, 0.0, StateEstimate(), 0.005, LIMITS)
    assert tx > 0 and ty == 0 and tz == 0  # roll right wanted -> positive roll torque
    c.reset()
    tx, ty, tz = c.update(0.0, -0.1, 0.0, StateEstimate(), 0.005, LIMITS)
    assert ty < 0  # nose down wanted -> negative pitch torque
    c.reset()
    tx, ty, tz = c.update(0.0, 0.0, 1.0, StateEstimate(), 0.005, LIMITS)
    assert tz > 0  # yaw right (clockwise seen from above) wanted -> positive yaw torque
    # Damping from the gyro: rolling right at the reference -> negative torque.
    c.reset()
    tx, _, _ = c.update(0.0, 0.0, 0.0, StateEstimate(p_rad_s=1.0), 0.005, LIMITS)
    assert tx == pytest.approx(-M.jxx_kg_m2 * AttitudeGains.default().roll.kd)


def test_torque_is_inertia_times_the_pid_and_saturates():
    g = AttitudeGains.default()
    c = _ctrl()
    st = StateEstimate(roll_rad=0.02, pitch_rad=-0.01)
    tx, ty, _ = c.update(0.0, 0.0, 0.0, st, 0.005, LIMITS)
    assert tx == pytest.approx(-M.jxx_kg_m2 * g.roll.kp * 0.02)
    assert ty == pytest.approx(M.jyy_kg_m2 * g.pitch.kp * 0.01)
    c.reset()
    tx, ty, tz = c.update(0.6, -0.6, 3.0, StateEstimate(), 0.005, (1e-4, 2e-4, 3e-5))
    assert (tx, ty, tz) == (pytest.approx(1e-4), pytest.approx(-2e-4), pytest.approx(3e-5))
    assert c.saturated == (True, True, True)


def test_references_are_clamped():
    g = AttitudeGains(max_tilt_rad=math.radians(20), max_yaw_rate_rad_s=1.0)
    a, b = _ctrl(g), _ctrl(g)
    ta = a.update(math.radians(60), 0.0, 5.0, StateEstimate(), 0.005)
    tb = b.update(math.radians(20), 0.0, 1.0, StateEstimate(), 0.005)
    assert ta == pytest.approx(tb)


def test_yaw_rate_from_angle_wraps_and_clamps():
    c = _ctrl()
    kp = AttitudeGains.default().yaw_angle_kp
    assert c.yaw_rate_from_angle(0.1, 0.0) == pytest.approx(kp * 0.1)
    # 179 deg -> -179 deg is 2 deg to the right, not 358 deg to the left.
    r = c.yaw_rate_from_angle(math.radians(-179), math.radians(179))
    assert r == pytest.approx(kp * math.radians(2))
    assert c.yaw_rate_from_angle(3.0, 0.0) == AttitudeGains.default().max_yaw_rate_rad_s


def _roll_step(rate_hz: float, step_rad: float = math.radians(10), lag: float = 0.02, t_end: float = 1.5):
    """Jxx phi'' = tau_act, tau_act' = (tau_cmd - tau_act)/lag; one-sample measurement delay."""
    dt = 1.0 / rate_hz
    sub = max(1, int(round(2000 / rate_hz)))
    h = dt / sub
    c = _ctrl()
    phi = p = tau = 0.0
    meas = StateEstimate()
    out = []
    for k in range(int(t_end * rate_hz)):
        st = meas
        meas = StateEstimate(roll_rad=phi, p_rad_s=p)
        cmd, _, _ = c.update(step_rad, 0.0, 0.0, st, dt, LIMITS)
        for _ in range(sub):
            tau += (cmd - tau) * h / lag
            p += tau / M.jxx_kg_m2 * h
            phi += p * h
        out.append(((k + 1) * dt, phi))
    return out


@pytest.mark.parametrize("rate_hz", [200.0, 500.0, 1000.0])
def test_10_degree_roll_step_settles_well_damped(rate_hz):
    step = math.radians(10)
    tr = _roll_step(rate_hz)
    peak = max(x for _, x in tr)
    assert peak < 1.05 * step  # no oscillatory overshoot
    late = [t for t, x in tr if abs(x - step) > 0.02 * step]
    assert late[-1] < 0.5  # settles within 2 % in < 0.5 s
    assert abs(tr[-1][1] - step) < 0.015 * step  # the small ki (slow integral pole) trims the last ~1 %
    # No oscillation: the error changes sign at most twice.
    errs = [x - step for _, x in tr]
    flips = sum(1 for a, b in zip(errs, errs[1:]) if a * b < 0)
    assert flips <= 2


def test_roll_step_stays_stable_with_40ms_lag():
    step = math.radians(10)
    tr = _roll_step(500.0, lag=0.04, t_end=2.0)
    assert max(x for _, x in tr) < 1.25 * step
    assert abs(tr[-1][1] - step) < 0.01 * step


def test_yaw_rate_loop_tracks_a_rate_step_and_rejects_a_torque_bias():
    dt, sub = 0.005, 10
    h = dt / sub
    c = _ctrl()
    r = tau = 0.0
    bias = 5e-5  # N m (control-spec §4 yaw payload bias)
    meas = StateEstimate()
    for _ in range(int(3.0 / dt)):
        st = meas
        meas = StateEstimate(r_rad_s=r)
        _, _, cmd = c.update(0.0, 0.0, 1.0, st, dt, LIMITS)
        for _ in range(sub):
            tau += (cmd - tau) * h / 0.02
            r += (tau + bias) / M.jzz_kg_m2 * h
    assert r == pytest.approx(1.0, abs=0.01)
    assert not c.saturated[2]


def test_reset_clears_integrators():
    c = _ctrl()
    for _ in range(100):
        c.update(0.1, 0.1, 0.5, StateEstimate(), 0.005, LIMITS)
    assert c.roll_axis.integral != 0.0 and c.yaw_rate_axis.integral != 0.0
    c.reset()
    assert c.roll_axis.integral == c.pitch_axis.integral == c.yaw_rate_axis.integral == 0.0
    g = AttitudeGains(roll=PidGains(kp=100.0, ki=0.0, kd=20.0))
    assert _ctrl(g).roll_axis.gains.kp == 100.0
