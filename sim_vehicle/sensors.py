"""Measured state: seeded Gaussian noise and a delay line of whole control periods.

``Sensors.sample(truth)`` is called once per control period: it adds noise to a copy of the
true state, pushes it into the delay line and returns the sample ``delay_samples`` calls old
(until the line has filled, the oldest sample taken). Parrot's model uses one sample of delay
(``sensordelay = 1``). Noise uses ``random.Random`` seeded per stream (the same seed gives the
same sequence on every platform), its ``gauss`` values drawn many at once by
``sim_vehicle.gauss_stream.gauss_block`` (the values those calls return); a zero standard deviation
draws nothing, so a noiseless configuration leaves the random stream untouched.
"""

from __future__ import annotations

import math
import random
from collections import deque

import numpy as np

from controllers.jit import kernel
from controllers.types import StateEstimate
from sim_vehicle.gauss_stream import gauss_block
from sim_vehicle.params import NoiseConfig

__all__ = ["Sensors", "noisy_yaw"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_AHEAD = 256  # samples' noise drawn at once on the per-sample path


@kernel("float64(float64, float64)")
def noisy_yaw(yaw, noise):
    """A yaw (rad) plus its noise, kept in (-pi, pi] like the truth: the one wrap of both the
    per-period sample and the compiled closed loop."""
    y = yaw + noise
    if y > _PI:
        y -= _TWO_PI
    elif y <= -_PI:
        y += _TWO_PI
    return y


class Sensors:
    """Noise plus delay. ``seed`` is any int; the stream is named so that other streams seeded
    from the same int (wind) are independent of it."""

    __slots__ = ("noise", "delay_samples", "_rng", "_line", "_seed", "_sp", "_sv", "_sa", "_sr", "_noisy", "_ahead",
                 "_ahead_i")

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
        self._ahead: list[list[float]] = []  # draws taken from the stream, not handed out yet
        self._ahead_i = 0

    def reset(self) -> None:
        """Empty the delay line and restart the random stream from the seed."""
        self._line.clear()
        self._rng = random.Random(f"fxt-sensors-{self._seed}")
        self._ahead = []
        self._ahead_i = 0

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

    @property
    def noisy(self) -> bool:
        """Whether any standard deviation is nonzero (else a sample draws nothing)."""
        return self._noisy

    @property
    def noisy_groups(self) -> tuple[bool, bool, bool, bool]:
        """Which groups of three fields get noise: position, velocity, attitude, body rates."""
        return (bool(self._sp), bool(self._sv), bool(self._sa), bool(self._sr))

    def draws(self, periods: int) -> np.ndarray:
        """The noise of the next ``periods`` samples, (periods, 12) in StateEstimate field order
        (0 where a group's standard deviation is 0), taken from the stream exactly as that many
        calls of :meth:`sample` take it (the stream advances): the compiled closed loop adds row k
        to its k-th sample."""
        ahead = self._ahead[self._ahead_i:self._ahead_i + periods]
        self._ahead_i += len(ahead)
        rest = self._draw_block(periods - len(ahead))
        return np.vstack([np.array(ahead).reshape(-1, 12), rest]) if ahead else rest

    def _draw_block(self, periods: int) -> np.ndarray:
        """Each nonzero group draws three ``gauss(0, std)`` per sample, groups in field order
        (gauss_block: the values of those calls, drawn at once)."""
        out = np.zeros((periods, 12))
        stds = [(first, s) for first, s in ((0, self._sp), (3, self._sv), (6, self._sa), (9, self._sr)) if s]
        if stds and periods > 0:
            z = gauss_block(self._rng, periods * 3 * len(stds)).reshape(periods, len(stds), 3)
            for j, (first, s) in enumerate(stds):
                out[:, first:first + 3] = 0.0 + z[:, j, :] * s  # gauss's mu + z * sigma
        return out

    def _period_draws(self) -> list[float]:
        """One sample's draws in StateEstimate field order; a group with std 0 draws nothing.
        Drawn _AHEAD samples at a time (one block costs about what three samples' draws did)."""
        if self._ahead_i >= len(self._ahead):
            self._ahead = self._draw_block(_AHEAD).tolist()
            self._ahead_i = 0
        self._ahead_i += 1
        return self._ahead[self._ahead_i - 1]

    def _add_noise(self, m: StateEstimate) -> None:
        d = self._period_draws()
        if self._sp:
            m.x_m += d[0]
            m.y_m += d[1]
            m.z_m += d[2]
        if self._sv:
            m.vx_m_s += d[3]
            m.vy_m_s += d[4]
            m.vz_m_s += d[5]
        if self._sa:
            m.roll_rad += d[6]
            m.pitch_rad += d[7]
            m.yaw_rad = noisy_yaw(m.yaw_rad, d[8])
        if self._sr:
            m.p_rad_s += d[9]
            m.q_rad_s += d[10]
            m.r_rad_s += d[11]
