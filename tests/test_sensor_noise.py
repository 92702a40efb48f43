"""The sensors' noise stream: drawn in blocks (sim_vehicle.gauss_stream.gauss_block) for the
compiled closed loop and per sample for the stepped one, both exactly the values of the
``random.Random.gauss`` calls the sensors made before (compared bit for bit)."""

import math
import random

import numpy as np
import pytest

from controllers.types import StateEstimate
from sim_vehicle.gauss_stream import gauss_block
from sim_vehicle.params import NoiseConfig
from sim_vehicle.sensors import Sensors


@pytest.mark.parametrize("n", [0, 1, 2, 3, 10, 12_001])
def test_a_block_is_the_values_of_that_many_gauss_calls(n):
    a, b = random.Random("fxt-sensors-5"), random.Random("fxt-sensors-5")
    assert np.array_equal(gauss_block(a, n), np.array([b.gauss(0.0, 1.0) for _ in range(n)]))
    # the stream is left where the calls leave it (gauss_next included): they continue alike
    mixed = [a.gauss(0.0, 1.0)] + gauss_block(a, 5).tolist() + [a.gauss(0.0, 2.0)] + gauss_block(a, 2).tolist()
    assert mixed == [b.gauss(0.0, 1.0) for _ in range(6)] + [b.gauss(0.0, 2.0)] + [b.gauss(0.0, 1.0) for _ in range(2)]
    assert a.getstate() == b.getstate()


def _old_sample_noise(rng: random.Random, noise: NoiseConfig, m: StateEstimate) -> None:
    """The per-sample noise as the sensors added it before the block draws (issue 14)."""
    gauss = rng.gauss
    if noise.pos_std_m:
        m.x_m += gauss(0.0, noise.pos_std_m)
        m.y_m += gauss(0.0, noise.pos_std_m)
        m.z_m += gauss(0.0, noise.pos_std_m)
    if noise.vel_std_m_s:
        m.vx_m_s += gauss(0.0, noise.vel_std_m_s)
        m.vy_m_s += gauss(0.0, noise.vel_std_m_s)
        m.vz_m_s += gauss(0.0, noise.vel_std_m_s)
    if noise.att_std_rad:
        m.roll_rad += gauss(0.0, noise.att_std_rad)
        m.pitch_rad += gauss(0.0, noise.att_std_rad)
        y = m.yaw_rad + gauss(0.0, noise.att_std_rad)
        if y > math.pi:
            y -= 2.0 * math.pi
        elif y <= -math.pi:
            y += 2.0 * math.pi
        m.yaw_rad = y
    if noise.rate_std_rad_s:
        m.p_rad_s += gauss(0.0, noise.rate_std_rad_s)
        m.q_rad_s += gauss(0.0, noise.rate_std_rad_s)
        m.r_rad_s += gauss(0.0, noise.rate_std_rad_s)


NOISES = [NoiseConfig.scaled(1.0), NoiseConfig(att_std_rad=0.3), NoiseConfig(pos_std_m=0.01, rate_std_rad_s=0.02),
          NoiseConfig(vel_std_m_s=0.05)]


@pytest.mark.parametrize("noise", NOISES, ids=range(len(NOISES)))
def test_samples_carry_the_noise_they_carried_before(noise):
    sensors = Sensors(noise, delay_samples=0, seed=9)
    rng = random.Random("fxt-sensors-9")
    for k in range(300):
        truth = StateEstimate(0.1 * k, -0.2, -1.0, 0.01, 0.0, -0.3, 0.05, -0.02, 3.1 - 0.02 * k, 0.1, 0.2, -0.3)
        want = truth.copy()
        _old_sample_noise(rng, noise, want)
        got = sensors.sample(truth)
        assert got == want, k


@pytest.mark.parametrize("noise", NOISES, ids=range(len(NOISES)))
def test_draws_are_what_the_samples_would_add(noise):
    a, b = Sensors(noise, 0, 2), Sensors(noise, 0, 2)
    block = a.draws(50)
    for k in range(50):
        zero = StateEstimate()
        got = b.sample(zero)
        fields = [got.x_m, got.y_m, got.z_m, got.vx_m_s, got.vy_m_s, got.vz_m_s, got.roll_rad, got.pitch_rad,
                  got.yaw_rad, got.p_rad_s, got.q_rad_s, got.r_rad_s]
        assert fields == block[k].tolist(), k  # |noise| < pi here: no yaw wrap


def test_a_noiseless_sensor_draws_nothing():
    s = Sensors(NoiseConfig(), 1, 0)
    state = s._rng.getstate()
    assert not s.noisy and not s.draws(10).any()
    assert s._rng.getstate() == state


def test_block_and_sample_draws_interleave_on_one_stream():
    """The per-sample path draws ahead; a block drawn after some samples continues where they stopped."""
    noise = NoiseConfig.scaled(1.0)
    a, b = Sensors(noise, 0, 4), Sensors(noise, 0, 4)
    got = [a._period_draws() for _ in range(3)] + a.draws(300).tolist() + [a._period_draws() for _ in range(2)]
    assert got == b.draws(305).tolist()
    a.reset()
    assert a.draws(2).tolist() == Sensors(noise, 0, 4).draws(2).tolist()
