"""PID channel with the same interface as the fixed-time law (so a cascade can swap laws).

One second-order channel ``y'' = f1 + v + d``. With the error ``e = y - y_r`` (measured minus
reference) and ``I = int e dt``, the law is

    v = y_r'' - f1 - kp*e - kd*e_dot - ki*I                      (eq. 3 corrected, E3; core of E6)

clamped to ``[max(v_min, output_min), min(v_max, output_max)]``. The output ``v`` is in the
channel's acceleration units (m/s^2, rad/s^2): the caller scales it to N or N m. All gains are
positive for negative feedback (the paper's eq. 3 prints the integral gain as k_px and makes the
law positive feedback: E3).

Anti-windup is conditional integration (control-spec §2.1): the forward-Euler integral
``I += e*dt`` is frozen while the output is clamped and integrating ``e`` would push the
unclamped output further past the clamp (clamped high and ``e < 0``, or clamped low and
``e > 0``; ``v`` decreases as ``I`` grows because ``ki > 0``). ``integral_limit`` bounds ``|I|``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from controllers import laws as L

_law_update = L.law_update

__all__ = ["PidGains", "PidAxis"]

_INF = math.inf


def _finite_nonneg(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def _not_nan(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or math.isnan(value):
        raise ValueError(f"{name} must be a number (inf allowed), got {value!r}")


@dataclass(frozen=True, slots=True)
class PidGains:
    """Gains of one PID channel, in acceleration units of the channel.

    kp: 1/s^2, kd: 1/s, ki: 1/s^3 (for a position channel; the same per rad for angles).
    integral_limit: bound on |I| (error units x s); inf = no bound.
    output_min/output_max: clamp on v (acceleration units); combined with the per-call
        v_min/v_max of ``PidAxis.update`` (the tighter wins).
    derivative_filter_hz: cut-off of the first-order filter on the backward difference of e,
        used only when ``update`` gets ``e_dot=None``; None = unfiltered backward difference.
    """

    kp: float
    ki: float
    kd: float
    integral_limit: float = _INF
    output_min: float = -_INF
    output_max: float = _INF
    derivative_filter_hz: float | None = None

    def __post_init__(self) -> None:
        _finite_nonneg("kp", self.kp)
        _finite_nonneg("ki", self.ki)
        _finite_nonneg("kd", self.kd)
        _not_nan("integral_limit", self.integral_limit)
        if self.integral_limit <= 0:
            raise ValueError(f"integral_limit must be > 0 (inf = no limit), got {self.integral_limit!r}")
        _not_nan("output_min", self.output_min)
        _not_nan("output_max", self.output_max)
        if not self.output_min < self.output_max:
            raise ValueError(
                f"output_min must be < output_max, got {self.output_min!r} >= {self.output_max!r}"
            )
        if self.derivative_filter_hz is not None:
            f = self.derivative_filter_hz
            if not (isinstance(f, (int, float)) and math.isfinite(f) and f > 0):
                raise ValueError(f"derivative_filter_hz must be None or a finite number > 0, got {f!r}")

    # ---- constructors -------------------------------------------------------------------
    @classmethod
    def from_poles(cls, p1: complex, p2: complex, p3: complex, **limits: float) -> "PidGains":
        """Gains placing the closed-loop poles of ``y'' = v`` at ``-p1, -p2, -p3`` (rad/s).

        The loop ``I''' + kd I'' + kp I' + ki I = 0`` has the characteristic polynomial
        ``(l + p1)(l + p2)(l + p3)``, so kd = sum p, kp = sum of pairwise products, ki = prod p.
        Complex poles must come in conjugate pairs with positive real parts. ``limits`` are passed
        on (integral_limit, output_min, output_max, derivative_filter_hz).
        """
        ps = [complex(p) for p in (p1, p2, p3)]
        if any(not (math.isfinite(p.real) and math.isfinite(p.imag)) or p.real <= 0 for p in ps):
            raise ValueError(f"poles must be finite with a positive real part (roots at -p), got {ps!r}")
        kd = ps[0] + ps[1] + ps[2]
        kp = ps[0] * ps[1] + ps[0] * ps[2] + ps[1] * ps[2]
        ki = ps[0] * ps[1] * ps[2]
        tol = 1e-9 * max(1.0, abs(kd), abs(kp), abs(ki))
        if max(abs(kd.imag), abs(kp.imag), abs(ki.imag)) > tol:
            raise ValueError(f"complex poles must come in conjugate pairs, got {ps!r}")
        return cls(kp=kp.real, ki=ki.real, kd=kd.real, **limits)

    @classmethod
    def from_surface(cls, kp_surface: float, ki_surface: float, k_linear: float, **limits: float) -> "PidGains":
        """The PID equal to the linear reaching law ``v = ... - kp_s e' - ki_s e - K s`` with
        ``s = kp_s e + e' + ki_s I``: Kp = ki_s + K kp_s, Kd = kp_s + K, Ki = K ki_s.

        With the altitude surface (12, 36) and K = k1/eps + k4 = 18 this is "PID matched"
        (control-spec §4): Kp 252, Kd 30, Ki 648.
        """
        return cls(
            kp=ki_surface + k_linear * kp_surface,
            ki=k_linear * ki_surface,
            kd=kp_surface + k_linear,
            **limits,
        )

    def time_scaled(self, factor: float) -> "PidGains":
        """The same loop ``factor`` times slower (see FixedTimeGains.time_scaled): kp/f^2, kd/f,
        ki/f^3, the integral bound times f, the output clamps over f^2."""
        f = float(factor)
        if not (math.isfinite(f) and f > 0.0):
            raise ValueError(f"time-scale factor must be a finite number > 0, got {factor!r}")
        return replace(self, kp=self.kp / f ** 2, kd=self.kd / f, ki=self.ki / f ** 3,
                       integral_limit=self.integral_limit * f, output_min=self.output_min / f ** 2,
                       output_max=self.output_max / f ** 2)

    @classmethod
    def altitude_tuned(cls) -> "PidGains":
        """"PID tuned" altitude baseline (control-spec §4): poles (l+9)^3, Kp 243, Kd 27, Ki 729."""
        return cls.from_poles(9.0, 9.0, 9.0)

    @classmethod
    def yaw_tuned(cls) -> "PidGains":
        """"PID tuned" yaw baseline (control-spec §4): poles (l+7)^3, Kp 147, Kd 21, Ki 343."""
        return cls.from_poles(7.0, 7.0, 7.0)

    @classmethod
    def position_default(cls) -> "PidGains":
        """x/y position loop (m -> m/s^2) of the 69 g quad: slow and well damped.

        kp 4, kd 3.2, ki 0.1: ideal closed-loop poles -1.59 +/- 1.18j and -0.026. A 1 m step on a
        double integrator with a 20 ms lag overshoots ~3 % and settles to 2 % in ~4 s
        (tests/test_pid.py); ki = 0.5 overshoots > 10 % (the integral zero), so ki only trims a
        slow bias (wind, trim) of up to ki*integral_limit = 0.5 m/s^2. The output limit
        4.5 m/s^2 ~ g tan(25 deg) is the outer loop's tilt budget (control-spec §2.3).
        """
        return cls(kp=4.0, ki=0.1, kd=3.2, integral_limit=5.0, output_min=-4.5, output_max=4.5)

    def with_limits(self, **changes: float) -> "PidGains":
        """A copy with some fields changed (validated again)."""
        fields = {
            "kp": self.kp, "ki": self.ki, "kd": self.kd, "integral_limit": self.integral_limit,
            "output_min": self.output_min, "output_max": self.output_max,
            "derivative_filter_hz": self.derivative_filter_hz,
        }
        fields.update(changes)
        return PidGains(**fields)


class PidAxis(L.LawState):
    """One PID channel; same interface as ``FixedTimeSMC`` (see the module docstring).

    After ``update``: ``v_unclamped``, ``saturated`` (output was clamped), ``integral`` (after
    this step's integration), ``s`` (the PID's equivalent surface ``e_dot + (kp/kd) e + (ki/kd) I``
    with the I used in this step's output when kd > 0, else e), ``e_dot`` (the rate used).
    """

    __slots__ = (
        "gains", "_kp", "_ki", "_kd", "_ilim", "_omin", "_omax", "_tau_d", "_kp_kd", "_ki_kd",
    )

    def __init__(self, gains: PidGains, integral0: float = 0.0) -> None:
        if not isinstance(gains, PidGains):
            raise TypeError(f"gains must be PidGains, got {type(gains).__name__}")
        self.gains = gains
        self._kp = float(gains.kp)
        self._ki = float(gains.ki)
        self._kd = float(gains.kd)
        self._ilim = float(gains.integral_limit)
        self._omin = float(gains.output_min)
        self._omax = float(gains.output_max)
        f = gains.derivative_filter_hz
        self._tau_d = 0.0 if f is None else 1.0 / (2.0 * math.pi * f)
        self._kp_kd = self._kp / self._kd if self._kd > 0 else 0.0
        self._ki_kd = self._ki / self._kd if self._kd > 0 else 0.0
        # the compiled law's constants and state (controllers.laws): update() runs law_update
        self._g, self._st = L.new_law_arrays()
        g = self._g
        g[L.G_KIND] = L.LAW_PID
        g[L.G_P_KP], g[L.G_P_KI], g[L.G_P_KD] = self._kp, self._ki, self._kd
        g[L.G_P_ILIM], g[L.G_P_OMIN], g[L.G_P_OMAX] = self._ilim, self._omin, self._omax
        g[L.G_P_TAU_D], g[L.G_P_KP_KD], g[L.G_P_KI_KD] = self._tau_d, self._kp_kd, self._ki_kd
        self.reset(integral0)

    @property
    def e_dot(self) -> float:
        return self._st.item(L.L_E_DOT)

    @e_dot.setter
    def e_dot(self, value: float) -> None:
        self._st[L.L_E_DOT] = value

    @property
    def _prev_e(self) -> float | None:
        st = self._st
        return st.item(L.L_PREV_E) if st.item(L.L_HAS_PREV) != 0.0 else None

    @_prev_e.setter
    def _prev_e(self, value: float | None) -> None:
        st = self._st
        if value is None:
            st[L.L_HAS_PREV] = 0.0
            st[L.L_PREV_E] = 0.0
        else:
            st[L.L_HAS_PREV] = 1.0
            st[L.L_PREV_E] = value

    @property
    def _d_filt(self) -> float:
        return self._st.item(L.L_D_FILT)

    @_d_filt.setter
    def _d_filt(self, value: float) -> None:
        self._st[L.L_D_FILT] = value

    def reset(self, integral0: float = 0.0) -> None:
        """Clear the state; start the integral at ``integral0`` (clipped to the integral limit)."""
        if not math.isfinite(integral0):
            raise ValueError(f"integral0 must be finite, got {integral0!r}")
        self._st[:] = 0.0
        self.integral = max(-self._ilim, min(self._ilim, float(integral0)))

    def update(
        self,
        e: float,
        e_dot: float | None,
        ref_acc: float,
        dt: float,
        v_min: float = -_INF,
        v_max: float = _INF,
        f1: float = 0.0,
    ) -> float:
        """One control period: return v (acceleration units) clamped to the limits.

        e = y - y_r, e_dot = y' - y_r' (pass the estimator's rate; None = differentiate e with
        the first-order filter of ``derivative_filter_hz``), ref_acc = y_r'', dt > 0 (s), f1 the
        known drift of the channel. Inputs must be finite. The law is the compiled kernel
        ``controllers.laws.law_update``: v = ref_acc - f1 - kp e - kd e' - ki I clamped to the
        limits and [output_min, output_max], conditional integration, I clipped to integral_limit.
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        if e_dot is None:
            return _law_update(self._g, self._st, e, 0.0, 0.0, ref_acc, dt, v_min, v_max, f1)
        return _law_update(self._g, self._st, e, e_dot, 1.0, ref_acc, dt, v_min, v_max, f1)

    def bumpless_init(
        self, v_target: float, e: float, e_dot: float | None, ref_acc: float, f1: float = 0.0
    ) -> None:
        """Set the integral so that the next ``update`` with the same inputs returns ``v_target``.

        Used to switch controllers in flight without a command jump. With ki = 0 there is no
        state to set and the output is whatever the P and D terms give. The integral is clipped
        to ``integral_limit`` (then v_target is reproduced only as far as the limit allows).
        With ``e_dot=None`` the derivative filter is re-seeded at rate 0 from this e.
        """
        if e_dot is None:
            self._prev_e = e
            self._d_filt = 0.0
            e_dot = 0.0
        if self._ki > 0.0:
            i = (ref_acc - f1 - self._kp * e - self._kd * e_dot - v_target) / self._ki
            if not math.isfinite(i):
                raise ValueError("bumpless_init needs finite inputs")
            self.integral = max(-self._ilim, min(self._ilim, i))
