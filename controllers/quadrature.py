"""Double-exponential (exp-sinh) quadrature on the half line, for the reaching-time integral of
:mod:`controllers.bounds`.

The only integral the project needs is T* = integral over (0, inf) of 1/(kappa + k4 s + k2 s^a + k3 s^g),
whose integrand may blow up like s^-g at 0 (kappa = 0), decays like s^-a at infinity (a may be close
to 1), and has its features at scales s ~ (kappa/k3)^(1/g) that span many decades. The substitution
s = exp(pi/2 sinh t) turns both ends into double-exponential decay and every decade of s into a
bounded stretch of t, so the trapezoidal rule in t converges exponentially (Takahasi & Mori 1974;
the exp-sinh rule of Bailey, Jeyabalan & Li 2005). It replaces scipy.integrate.quad here (which
returns negative or wrong values with warnings for some of these gains), and with it scipy, a 140 MB
install, as a run-time dependency.
"""

from __future__ import annotations

import math
from typing import Callable

__all__ = ["integrate_half_line"]

_MAX_EXPONENT = 700.0  # |pi/2 sinh t| <= 700: s stays inside 1e-304 .. 1e304


def _term(f: Callable[[float], float], t: float) -> float:
    """The transformed integrand f(s) ds/dt at t (0 where s under- or overflows: f's share is nil there)."""
    u = 0.5 * math.pi * math.sinh(t)
    s = math.exp(u)
    try:
        return f(s) * s * 0.5 * math.pi * math.cosh(t)
    except (OverflowError, ZeroDivisionError):
        return 0.0


def _level(f: Callable[[float], float], h: float, odd_only: bool) -> float:
    """Sum of the transformed integrand over t = k h (k odd only with ``odd_only``), both signs."""
    total = 0.0 if odd_only else _term(f, 0.0)
    k = 1
    step = 2 if odd_only else 1
    t_max = math.asinh(_MAX_EXPONENT / (0.5 * math.pi))
    while k * h <= t_max:
        t = k * h
        total += _term(f, t) + _term(f, -t)
        k += step
    return total


def integrate_half_line(f: Callable[[float], float], rel_tol: float = 1e-13, max_level: int = 14) -> float:
    """The integral of ``f`` over (0, inf) (``f`` positive or of one sign, integrable, possibly
    singular at 0; never evaluated at 0 or inf). Halves the step until two levels agree to
    ``rel_tol``; raises ArithmeticError if they never do or the sum is not finite."""
    h = 0.5
    total = _level(f, h, odd_only=False)
    estimate = total * h
    for _ in range(max_level):
        h *= 0.5
        total += _level(f, h, odd_only=True)
        refined = total * h
        if not math.isfinite(refined):
            raise ArithmeticError(f"exp-sinh quadrature: non-finite sum {refined}")
        if abs(refined - estimate) <= rel_tol * abs(refined):
            return refined
        estimate = refined
    raise ArithmeticError(f"exp-sinh quadrature did not converge to {rel_tol:g} in {max_level} levels")
