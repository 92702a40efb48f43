"""Measured state: seeded Gaussian noise and a delay line of whole control periods.

``Sensors.sample(truth)`` is called once per control period: it adds noise to a copy of the
true state, pushes it into the delay line and returns the sample ``delay_samples`` calls old
(until the line has filled, the oldest sample taken). Parrot's model uses one sample of delay
(``sensordelay = 1``). Noise uses ``random.Random`` seeded per stream (cheap per scalar, and the
same seed gives the same sequence on every platform); a zero standard deviation draws nothing,
so a noiseless configuration leaves the random stream untouched.
"""

from __future__ import annotations

import math
import random
from collections import deque

from controllers.types import StateEstimate
from sim_vehicle.params import NoiseConfig

__all__ = ["Sensors"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


class Sensors:
    """Noise plus delay. ``seed`` is any int; the stream is named so that other streams seeded
    from the same int (wind) are independent of it."""

    __slots__ = ("noise", "delay_samples", "_rng", "_line", "_seed", "_sp", "_sv", "_sa", "_sr", "_noisy")

    def __init__(self, noise: NoiseConfig = NoiseConfig(), delay_samples: int = 1, seed: int = 0) -> None:
        if not isinstance(noise, NoiseConfig):
            raise TypeError(f"noise must be a NoiseConfig, got {type(noise).__name__}")
        if not (isinstance(delay_samples, int) and not isinstance(delay_samples, bool) and delay_samples >= 0):
            raise ValueError(f"delay_samples must be an integer >= 0, got {delay_samples!r}")
        self.noise = noise
        self.delay_samples = delay_samples
        self._seed = seed
        self._sp, self._sv = noise.pos_std_m, noise.vel_std_m_s
        self._sa, self._sr = noise.att_std_rad, noise.rate_std_rad_s
        self._noisy = bool(self._sp or self._sv or self._sa or self._sr)  # else sample() skips the noise
        self._line: deque[StateEstimate] = deque(maxlen=delay_samples + 1)
        self._rng = random.Random(f"fxt-sensors-{seed}")

    def reset(self) -> None:
        """Empty the delay line and restart the random stream from the seed."""
        self._line.clear()
        self._rng = random.Random(f"fxt-sensors-{self._seed}")

    def clear(self) -> None:
        """Empty the delay line only (the random stream continues)."""
        self._line.clear()

    def sample(self, truth: StateEstimate, *, owned: bool = False) -> StateEstimate:
        """Take one noisy sample of ``truth`` now and return the one ``delay_samples`` calls old.

        The returned object is owned by the caller. The input is copied first, unless
        ``owned=True`` says the caller hands it over (it is then noised in place and kept).
        """
        m = truth if owned else truth.copy()
        if self._noisy:
            self._add_noise(m)
        line = self._line
        line.append(m)
        # maxlen = delay + 1: once full the left end is `delay` calls old and is evicted by the
        # next append, so it is handed out once; before that the oldest is handed out repeatedly
        if len(line) <= self.delay_samples:
            return line[0].copy()
        return line[0]

    def _add_noise(self, m: StateEstimate) -> None:
        gauss = self._rng.gauss
        s = self._sp
        if s:
            m.x_m += gauss(0.0, s)
            m.y_m += gauss(0.0, s)
            m.z_m += gauss(0.0, s)
        s = self._sv
        if s:
            m.vx_m_s += gauss(0.0, s)
            m.vy_m_s += gauss(0.0, s)
            m.vz_m_s += gauss(0.0, s)
        s = self._sa
        if s:
            m.roll_rad += gauss(0.0, s)
            m.pitch_rad += gauss(0.0, s)
            y = m.yaw_rad + gauss(0.0, s)
            # keep yaw in (-pi, pi] like the truth
            if y > _PI:
                y -= _TWO_PI
            elif y <= -_PI:
                y += _TWO_PI
            m.yaw_rad = y
        s = self._sr
        if s:
            m.p_rad_s += gauss(0.0, s)
            m.q_rad_s += gauss(0.0, s)
            m.r_rad_s += gauss(0.0, s)
