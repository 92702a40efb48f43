"""The person who turns the vehicle during PX4's accelerometer and magnetometer calibrations.

Those calibrations need someone to hold the vehicle still on each of its six sides in turn (and,
for the magnetometer, to rotate it about the vertical on each side). The emulator plays that
person: it reads the calibration's STATUSTEXTs as a person would ("... side done, rotate to a
different side" -> after ``delay_s`` turn to the next side; "[cal] Rotate vehicle" -> spin about
the vertical until that side is done) and shows the calibration what the IMU of a vehicle held
that way reads: the vehicle's own readings rotated by the person's hold.

Only the calibration sees the turned vehicle: the physics (a vehicle on the ground stays level on
the ground) and the telemetry (ATTITUDE, HIGHRES_IMU) do not, so a client that draws the vehicle
while it is "turned" sees it level.

Vectors are body FRD; a hold ``R`` maps what the vehicle reads now to what the held vehicle reads.
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = ["Vec3", "ImuSample", "CalibrationPerson", "SIDE_DIRECTIONS", "SIDE_ORDER"]

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

_I3: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

# The accelerometer's unit reading on each side (PX4 detect_orientation: "back" = tail down reads
# +x g, ..., "down" = right side up reads -z g), PX4's side names.
SIDE_DIRECTIONS: dict[str, Vec3] = {
    "back": (1.0, 0.0, 0.0), "front": (-1.0, 0.0, 0.0), "left": (0.0, 1.0, 0.0),
    "right": (0.0, -1.0, 0.0), "up": (0.0, 0.0, 1.0), "down": (0.0, 0.0, -1.0),
}
# The person's order: starts where the vehicle is (right side up) and each turn is a quarter turn
# (never to the opposite side, whose turn axis would be undefined).
SIDE_ORDER = ("down", "back", "left", "front", "up", "right")


class ImuSample(NamedTuple):
    """One IMU reading: sim time (s), body rates (rad/s), specific force (m/s^2; at rest level
    (0, 0, -g)), magnetic field (gauss), all body FRD; the attitude estimate's roll and pitch (rad)."""

    t_s: float
    gyro_rad_s: Vec3
    accel_m_s2: Vec3
    mag_gauss: Vec3
    roll_rad: float
    pitch_rad: float


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _mat_vec(m: Mat3, v: Vec3) -> Vec3:
    return _dot(m[0], v), _dot(m[1], v), _dot(m[2], v)


def _mat_mul(a: Mat3, b: Mat3) -> Mat3:
    cols = tuple(zip(*b))
    return tuple(tuple(_dot(row, col) for col in cols) for row in a)  # type: ignore[return-value]


def _axis_angle(axis: Vec3, angle_rad: float) -> Mat3:
    """Rotation by ``angle_rad`` about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    k = 1.0 - c
    return ((c + x * x * k, x * y * k - z * s, x * z * k + y * s),
            (y * x * k + z * s, c + y * y * k, y * z * k - x * s),
            (z * x * k - y * s, z * y * k + x * s, c + z * z * k))


class CalibrationPerson:
    """The emulated person. ``hear(t_s, text)`` for every calibration STATUSTEXT, ``view(sample)``
    for what the calibration reads at that sample's time.

    delay_s: after a side is done, the person waits this long before turning (s).
    turn_s: a quarter turn to the next side takes this long (s).
    spin_rad_s: the magnetometer's rotation about the vertical (rad/s).
    """

    __slots__ = ("delay_s", "turn_s", "spin_rad_s", "_hold", "_done", "_turn", "_spin", "_t")

    def __init__(self, delay_s: float = 0.5, turn_s: float = 1.0, spin_rad_s: float = 1.5) -> None:
        self.delay_s = delay_s
        self.turn_s = turn_s
        self.spin_rad_s = spin_rad_s
        self.reset()

    def reset(self) -> None:
        """Back to the vehicle as it stands (right side up), nothing done, not moving."""
        self._hold: Mat3 = _I3
        self._done: set[str] = set()
        self._turn: tuple[float, Mat3, Vec3, float] | None = None  # (start time, hold then, axis, angle)
        self._spin: Vec3 | None = None  # the axis spun about (mag calibration)
        self._t = 0.0

    @property
    def moving(self) -> bool:
        return self._turn is not None or self._spin is not None

    def hear(self, t_s: float, text: str) -> None:
        """React to one calibration text as the person would."""
        if text.startswith("[cal] calibration started"):
            self.reset()
        elif text.startswith(("[cal] calibration done", "[cal] calibration failed", "[cal] calibration cancelled")):
            self._spin = self._turn = None
        elif text == "[cal] Rotate vehicle":
            self._spin = self.vertical()
        elif text.endswith(" side done, rotate to a different side"):
            side = text[len("[cal] "):-len(" side done, rotate to a different side")]
            if side in SIDE_DIRECTIONS and side not in self._done:
                self._done.add(side)
                self._spin = None
                self._start_turn(t_s + self.delay_s)

    def vertical(self) -> Vec3:
        """The held vehicle's down direction as its accelerometer sees it (unit, body FRD)."""
        return _mat_vec(self._hold, SIDE_DIRECTIONS["down"])

    def _start_turn(self, t0_s: float) -> None:
        nxt = next((s for s in SIDE_ORDER if s not in self._done), None)
        if nxt is None:
            return
        a, b = self.vertical(), SIDE_DIRECTIONS[nxt]
        n = _cross(a, b)
        norm = math.sqrt(_dot(n, n))
        if norm < 1e-9:  # already there (or opposite: SIDE_ORDER never asks for that)
            return
        angle = math.atan2(norm, _dot(a, b))
        self._turn = (t0_s, self._hold, (n[0] / norm, n[1] / norm, n[2] / norm), angle)

    def _advance(self, t_s: float) -> Vec3:
        """Move the hold to ``t_s``; the hold's angular velocity (rad/s, body) now."""
        dt = max(0.0, t_s - self._t)
        self._t = t_s
        if self._spin is not None:
            self._hold = _mat_mul(_axis_angle(self._spin, self.spin_rad_s * dt), self._hold)
            w = -self.spin_rad_s  # the readings turn one way because the body turns the other
            return w * self._spin[0], w * self._spin[1], w * self._spin[2]
        if self._turn is None:
            return 0.0, 0.0, 0.0
        t0, start, axis, angle = self._turn
        if t_s < t0:
            return 0.0, 0.0, 0.0
        frac = min(1.0, (t_s - t0) / self.turn_s)
        self._hold = _mat_mul(_axis_angle(axis, angle * frac), start)
        if frac >= 1.0:
            self._turn = None
            return 0.0, 0.0, 0.0
        w = -angle / self.turn_s
        return w * axis[0], w * axis[1], w * axis[2]

    def view(self, s: ImuSample) -> ImuSample:
        """``s`` as the IMU of the held vehicle reads it (the hold advanced to ``s.t_s``)."""
        w = self._advance(s.t_s)
        g = _mat_vec(self._hold, s.gyro_rad_s)
        return s._replace(gyro_rad_s=(g[0] + w[0], g[1] + w[1], g[2] + w[2]),
                          accel_m_s2=_mat_vec(self._hold, s.accel_m_s2),
                          mag_gauss=_mat_vec(self._hold, s.mag_gauss))
