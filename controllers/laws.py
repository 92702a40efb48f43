"""The one implementation of the altitude/yaw/position laws' update, as a compiled kernel.

``law_update(g, st, ...)`` is FixedTimeSMC.update and PidAxis.update (same arguments, same
arithmetic in the same order): ``g`` holds one law's constants (layout G_*, G_KIND selects the
law), ``st`` its state (layout L_*), both float64 arrays. The Python classes own such a pair (or a
row of their cascade's arrays) and call this kernel; the cascade's and the attitude controller's
kernels call it too, so every path runs this code (issue 14).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.jit import kernel

__all__ = ["LawState", "law_update", "fxt_switching", "LAW_FXT", "LAW_PID", "G_LEN", "L_LEN", "new_law_arrays"]

LAW_FXT, LAW_PID = 0.0, 1.0

# ---- constants (G_*): G_KIND then the law's own --------------------------------------------------
G_KIND = 0
# fixed-time SMC
G_F_KP, G_F_KI, G_F_K1, G_F_K2, G_F_ALPHA, G_F_K3, G_F_GAMMA, G_F_K4, G_F_EPS, G_F_INV_EPS, G_F_SW = range(1, 12)
# PID
G_P_KP, G_P_KI, G_P_KD, G_P_ILIM, G_P_OMIN, G_P_OMAX, G_P_TAU_D, G_P_KP_KD, G_P_KI_KD = range(1, 10)
G_LEN = 12

# ---- state (L_*) ------------------------------------------------------------------------------
L_INTEGRAL, L_S, L_SATURATED, L_V_UNCLAMPED = 0, 1, 2, 3  # both laws (saturated: 1.0 / 0.0)
L_E_DOT, L_PREV_E, L_HAS_PREV, L_D_FILT = 4, 5, 6, 7  # PID: rate used, last e (if L_HAS_PREV), D filter
L_LEN = 8


class LawState:
    """The state both law classes keep in their compiled law's arrays (``_g`` constants, ``_st``
    state): ``integral``, ``s``, ``saturated``, ``v_unclamped``, and ``bind`` to a cascade's rows."""

    __slots__ = ("_g", "_st")

    def bind(self, g_row, st_row) -> None:
        """Move this law's constants and state into ``g_row``/``st_row`` (rows of a cascade's
        arrays, which its compiled step updates in place) and use them from now on."""
        g_row[:] = self._g
        st_row[:] = self._st
        self._g, self._st = g_row, st_row

    # state, kept in the compiled law's array
    @property
    def integral(self) -> float:
        return self._st.item(L_INTEGRAL)

    @integral.setter
    def integral(self, value: float) -> None:
        self._st[L_INTEGRAL] = value

    @property
    def s(self) -> float:
        return self._st.item(L_S)

    @s.setter
    def s(self, value: float) -> None:
        self._st[L_S] = value

    @property
    def saturated(self) -> bool:
        return self._st.item(L_SATURATED) != 0.0

    @saturated.setter
    def saturated(self, value: bool) -> None:
        self._st[L_SATURATED] = 1.0 if value else 0.0

    @property
    def v_unclamped(self) -> float:
        return self._st.item(L_V_UNCLAMPED)

    @v_unclamped.setter
    def v_unclamped(self, value: float) -> None:
        self._st[L_V_UNCLAMPED] = value


def new_law_arrays() -> tuple[np.ndarray, np.ndarray]:
    """A fresh (constants, state) pair of one law."""
    return np.zeros(G_LEN), np.zeros(L_LEN)


@kernel("float64(float64[::1], float64)")
def fxt_switching(g, s):
    """The fixed-time law's switching term k1 phi(s) + k4 s + k2 |s|^alpha sgn s + k3 |s|^gamma sgn s
    (acceleration units) for the constants ``g`` (G_F_*): FixedTimeSMC.switching_term, and the term
    law_update subtracts. 0 at s = 0 (and for a NaN s)."""
    if s > 0.0:
        a = s
    elif s < 0.0:
        a = -s
    else:
        a = 0.0
    if a > 0.0:
        code = g[G_F_SW]
        if code == 0.0:
            ph = s * g[G_F_INV_EPS]
            ph = 1.0 if ph > 1.0 else (-1.0 if ph < -1.0 else ph)
        elif code == 1.0:
            ph = 1.0 if s > 0.0 else -1.0
        else:
            ph = s / (a + g[G_F_EPS])
        mag = g[G_F_K2] * a ** g[G_F_ALPHA] + g[G_F_K3] * a ** g[G_F_GAMMA]
        return g[G_F_K1] * ph + g[G_F_K4] * s + (mag if s > 0.0 else -mag)
    return 0.0


@kernel("float64(float64[::1], float64[::1], float64, float64, float64, float64, float64, float64, float64, "
        "float64)")
def law_update(g, st, e, e_dot, has_e_dot, ref_acc, dt, v_min, v_max, f1):
    """One control period of the law in ``g``/``st``: v clamped to [v_min, v_max] (acceleration
    units). e = y - y_r; e_dot = y' - y_r' when ``has_e_dot`` != 0 (a PID without it
    differentiates e through its filter); dt > 0 (checked by the callers). Updates ``st``."""
    if g[G_KIND] == LAW_FXT:
        kp = g[G_F_KP]
        ki = g[G_F_KI]
        i = st[L_INTEGRAL]
        s = kp * e + e_dot + ki * i
        st[L_S] = s
        sw = fxt_switching(g, s)
        vu = ref_acc - f1 - kp * e_dot - ki * e - sw
        st[L_V_UNCLAMPED] = vu
        if vu > v_max:
            v = v_max
            st[L_SATURATED] = 1.0
            if e >= 0.0:  # clamped high: integrating e < 0 would raise v further
                st[L_INTEGRAL] = i + e * dt
        elif vu < v_min:
            v = v_min
            st[L_SATURATED] = 1.0
            if e <= 0.0:  # clamped low: integrating e > 0 would lower v further
                st[L_INTEGRAL] = i + e * dt
        else:
            v = vu
            st[L_SATURATED] = 0.0
            st[L_INTEGRAL] = i + e * dt
        return v

    # PID
    if has_e_dot == 0.0:
        raw = 0.0 if st[L_HAS_PREV] == 0.0 else (e - st[L_PREV_E]) / dt
        tau = g[G_P_TAU_D]
        if tau > 0.0:
            st[L_D_FILT] += (raw - st[L_D_FILT]) * (dt / (tau + dt))
            e_dot = st[L_D_FILT]
        else:
            e_dot = raw
    st[L_PREV_E] = e
    st[L_HAS_PREV] = 1.0
    st[L_E_DOT] = e_dot
    i = st[L_INTEGRAL]
    kd = g[G_P_KD]
    vu = ref_acc - f1 - g[G_P_KP] * e - kd * e_dot - g[G_P_KI] * i
    st[L_V_UNCLAMPED] = vu
    omax = g[G_P_OMAX]
    omin = g[G_P_OMIN]
    hi = v_max if v_max < omax else omax
    lo = v_min if v_min > omin else omin
    if vu > hi:
        v = hi
        st[L_SATURATED] = 1.0
        integrate = e >= 0.0  # clamped high: e < 0 would raise v further (deepen)
    elif vu < lo:
        v = lo
        st[L_SATURATED] = 1.0
        integrate = e <= 0.0  # clamped low: e > 0 would lower v further
    else:
        v = vu
        st[L_SATURATED] = 0.0
        integrate = True
    if kd > 0.0:
        st[L_S] = e_dot + g[G_P_KP_KD] * e + g[G_P_KI_KD] * i
    else:
        st[L_S] = e
    if integrate:
        i += e * dt
        lim = g[G_P_ILIM]
        if i > lim:
            i = lim
        elif i < -lim:
            i = -lim
        st[L_INTEGRAL] = i
    return v
