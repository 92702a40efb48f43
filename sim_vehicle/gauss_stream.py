"""Many values of ``random.Random.gauss`` at once, exactly the ones that many calls return.

The sensors draw their noise from a ``random.Random`` stream (seeded by name, the same sequence on
every platform); one ``gauss`` call costs ~0.5 us of interpreted Python, and a noisy 25 s flight
takes 60 000 of them. :func:`gauss_block` takes the Mersenne Twister words it needs in one
``getrandbits`` call (32-bit words, least significant first: the generator's order) and makes
``random()``'s 53-bit doubles and CPython's Box-Muller pairs (Lib/random.py, ``gauss``) from them
in a compiled kernel, with the same libm functions; the stream is left where those calls leave it,
``gauss_next`` included. tests/test_sensors.py holds it to ``Random.gauss`` value for value.
"""

from __future__ import annotations

import math
import random

import numpy as np

from controllers.jit import kernel

__all__ = ["gauss_block"]

_TWOPI = 2.0 * math.pi


@kernel("void(uint32[::1], float64[::1])")
def box_muller(words, out):
    """``out`` (even length) from ``words`` (2 per ``random()``, 4 per pair): CPython's gauss pairs
    z = cos(2 pi u1) sqrt(-2 log(1 - u2)), then sin(...) (the value ``gauss_next`` keeps)."""
    for p in range(out.shape[0] // 2):
        w = 4 * p
        u1 = ((words[w] >> 5) * 67108864.0 + (words[w + 1] >> 6)) * (1.0 / 9007199254740992.0)
        u2 = ((words[w + 2] >> 5) * 67108864.0 + (words[w + 3] >> 6)) * (1.0 / 9007199254740992.0)
        x2pi = u1 * _TWOPI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - u2))
        out[2 * p] = math.cos(x2pi) * g2rad
        out[2 * p + 1] = math.sin(x2pi) * g2rad


def gauss_block(rng: random.Random, n: int) -> np.ndarray:
    """The next ``n`` values of ``rng.gauss(0.0, 1.0)`` (an array), advancing ``rng`` exactly as
    those ``n`` calls would."""
    out = np.empty(n)
    first = 0
    if n and rng.gauss_next is not None:  # the second value of a pair a previous call made
        out[0] = rng.gauss_next
        rng.gauss_next = None
        first = 1
    rest = n - first
    pairs = (rest + 1) // 2
    if pairs:
        raw = rng.getrandbits(128 * pairs).to_bytes(16 * pairs, "little")
        z = np.empty(2 * pairs)
        box_muller(np.frombuffer(raw, dtype="<u4").astype(np.uint32), z)
        out[first:] = z[:rest]
        if rest % 2:
            rng.gauss_next = float(z[-1])
    return out
