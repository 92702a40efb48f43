"""The reaching-time integral's quadrature (controllers/quadrature.py) against an independent oracle:
the trapezoidal rule in v = log s with a fine step over the whole representable range (exact to
~1e-12 for these smooth, exponentially decaying integrands in v, but 100x slower)."""

import math

import pytest

from controllers.quadrature import integrate_half_line


def _log_trapezoid(f, h: float = 4e-3) -> float:
    total = 0.0
    for j in range(int(1400.0 / h)):
        s = math.exp(-700.0 + j * h)
        try:
            total += f(s) * s
        except OverflowError:
            pass
    return total * h


# (kappa, k4, k2, alpha, k3, gamma): the paper's altitude gains' shape, an s^-gamma singularity at 0
# (kappa = 0), a slow s^-1.06 tail, and a feature 14 decades below 1 (small kappa over large k3).
CASES = [(0.5, 2.0, 1.2, 1.5, 0.8, 0.5), (0.0, 0.0173, 42.1, 1.169, 0.0139, 0.807),
         (0.00359, 0.0, 0.135, 1.063, 0.0415, 0.933), (0.000109, 0.318, 52.5, 1.49, 3.6, 0.332)]


@pytest.mark.parametrize("kappa,k4,k2,alpha,k3,gamma", CASES)
def test_half_line_integral_matches_the_log_space_trapezoid(kappa, k4, k2, alpha, k3, gamma):
    def f(s):
        return 1.0 / (kappa + k4 * s + k2 * s**alpha + k3 * s**gamma)

    assert integrate_half_line(f) == pytest.approx(_log_trapezoid(f), rel=1e-10)


def test_known_closed_form():
    # integral over (0, inf) of 1 / (1 + s^2) = pi / 2; of s^-1/2 / (1 + s) = pi
    assert integrate_half_line(lambda s: 1.0 / (1.0 + s * s)) == pytest.approx(math.pi / 2, rel=1e-13)
    assert integrate_half_line(lambda s: 1.0 / (math.sqrt(s) * (1.0 + s))) == pytest.approx(math.pi, rel=1e-12)


def test_a_divergent_integral_is_refused():
    with pytest.raises(ArithmeticError):
        integrate_half_line(lambda s: 1.0 / s)  # log-divergent at both ends: the levels never agree
