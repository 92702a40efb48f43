"""Outer loop: desired accelerations -> roll/pitch references (corrected eqs. 4-5, E4/E5), NED.

The thrust must point along a_d = (a_x, a_y, g + v_up) (north, east, up components of the
specific force the rotors must produce). With ZYX Euler angles and the body z axis down, the
thrust direction -z_b has horizontal components f (cos psi sin theta cos phi + sin psi sin phi,
sin psi sin theta cos phi - cos psi sin phi) pointing opposite to the acceleration they give, and
vertical f cos theta cos phi. Rotating the horizontal command into the yaw frame
(forward = a_x cos psi + a_y sin psi, right = a_y cos psi - a_x sin psi) gives exactly

    roll  = asin(right / ||a_d||)
    pitch = atan2(-forward, g + v_up)

(control-spec §2.3, NED form; the printed eq. 5a is identically zero and both lack the m/Xi_z
normalisation: E5). One yaw, the measured one, is used throughout (E4). Accelerating north needs
nose down (pitch < 0); accelerating east needs roll right (roll > 0).
"""

from __future__ import annotations

import math

from controllers.jit import kernel

__all__ = ["tilt_from_acceleration", "tilt_from_acceleration_unchecked", "MIN_VERTICAL_FRACTION"]

# Below this fraction of g of commanded vertical specific force the command is (near) free
# fall: the thrust is ~0 and its direction is meaningless, so the attitude is levelled.
MIN_VERTICAL_FRACTION = 0.05


def tilt_from_acceleration(
    ax_n: float,
    ay_e: float,
    v_up: float,
    yaw: float,
    gravity: float,
    max_tilt_rad: float,
) -> tuple[float, float, bool]:
    """Roll and pitch references (rad) for a desired acceleration; return (roll_r, pitch_r, limited).

    ax_n, ay_e: desired horizontal acceleration, north and east (m/s^2, NED; E3's Lambda_x,y).
    v_up: the altitude law's commanded vertical acceleration, up-positive (m/s^2).
    yaw: measured yaw (rad). gravity > 0 (m/s^2). max_tilt_rad in (0, pi/2).

    Altitude has priority: the horizontal command is first scaled down so that
    ||(ax, ay)|| <= (g + v_up) tan(max_tilt), which keeps the tilt of a_d (hence of the thrust)
    within max_tilt; ``limited`` reports that scaling. If g + v_up < MIN_VERTICAL_FRACTION * g
    (a free-fall or downward-thrust command) the references are level and ``limited`` is True.
    """
    if not 0.0 < max_tilt_rad < 1.5707963267948966:
        raise ValueError(f"max_tilt_rad must be in (0, pi/2), got {max_tilt_rad!r}")
    if not gravity > 0.0:
        raise ValueError(f"gravity must be > 0, got {gravity!r}")
    return tilt_from_acceleration_unchecked(ax_n, ay_e, v_up, yaw, gravity, math.tan(max_tilt_rad))


def tilt_from_acceleration_unchecked(
    ax_n: float,
    ay_e: float,
    v_up: float,
    yaw: float,
    gravity: float,
    tan_max_tilt: float,
) -> tuple[float, float, bool]:
    """``tilt_from_acceleration`` without its argument checks, given ``tan(max_tilt_rad)``.

    For a caller that validated gravity and max_tilt_rad once (the cascade, at the control rate).
    The computation is the compiled kernel ``tilt_kernel`` (which the cascade's kernel calls).
    """
    roll, pitch, limited = tilt_kernel(ax_n, ay_e, v_up, yaw, gravity, tan_max_tilt)
    return roll, pitch, limited != 0.0


@kernel("UniTuple(float64, 3)(float64, float64, float64, float64, float64, float64)")
def tilt_kernel(ax_n, ay_e, v_up, yaw, gravity, tan_max_tilt):
    """(roll_r, pitch_r, limited 1.0/0.0): tilt_from_acceleration's computation."""
    az = gravity + v_up
    if not az >= MIN_VERTICAL_FRACTION * gravity:  # also catches NaN
        return 0.0, 0.0, 1.0
    h2 = ax_n * ax_n + ay_e * ay_e
    hmax = az * tan_max_tilt
    limited = 0.0
    if h2 > hmax * hmax:
        k = hmax / math.sqrt(h2)
        ax_n *= k
        ay_e *= k
        h2 = hmax * hmax
        limited = 1.0
    c = math.cos(yaw)
    sn = math.sin(yaw)
    forward = ax_n * c + ay_e * sn
    right = ay_e * c - ax_n * sn
    norm = math.sqrt(h2 + az * az)
    x = right / norm
    x = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)  # rounding guard
    return math.asin(x), math.atan2(-forward, az), limited
