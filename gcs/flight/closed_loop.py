"""The whole in-process closed loop in one compiled call (issue 14): ``fxt simulate`` and the
campaign's in-process tasks without per-period Python dispatch.

:func:`run_closed_loop` loops over the control periods and calls, per period, the very kernels
the per-period path (``gcs.simulate`` with ``loop="stepped"``: ``ControlPeriod.tick`` then
``SimVehicle.step``) reaches through its Python objects: ``truth_vector`` (the vehicle's
measurement), the sensors' ``noisy_yaw``, ``cascade_step`` (every law), ``vehicle_advance``
(onboard loop, mixer, rigid-body RK4). It works on those objects' own arrays, so no law and no
physics exists twice. What the Python side did between the kernels is re-expressed here on
floats, and is held to the stepped loop by tests/test_closed_loop.py: the payload schedule (rows
of constants prepared by ``RigidBody.constants_with_payload``), the sensor delay line, the
divergence test of ``ControlPeriod.tick``, the setpoint latch of ``SimVehicle.set_attitude_target``
/ ``set_torque_target`` (thrust clamped to [0, 1], torques to [-1, 1], the onboard loops reset
when the attitude mode is entered), the crash test, and the log row of ``ControlLog.append``.

Inputs prepared in Python before the call (:func:`fly_compiled`): the references sampled on the
control grid and clamped to the envelope (``ReferenceTrajectory.sample_grid``,
``FlightEnvelope.clamp_grid``), the sensor noise drawn from the sensors' own stream
(``Sensors.draws``) and the payload changes (``PayloadCursor.due`` on the grid).

Not supported (``fly_compiled`` returns None and the caller flies the stepped loop): a vehicle
whose step is not the compiled period (gusts, a personality's yaw tracking or rate loop, the rate
command, ``compiled_step`` off), kernels that are not compiled (``NUMBA_DISABLE_JIT``: the
stepped loop is as fast then). A non-finite setpoint, which the vehicle's setters refuse with a
ValueError, stops the kernel; the caller then flies the stepped loop, which raises that error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers import jit
from controllers.cascade import O_THRUST_SAT, O_YAW_SAT, cascade_step
from controllers.jit import kernel
from controllers.references import GRID_H, GRID_X, GRID_Y, GRID_YAW
from controllers.types import SetpointMode
from gcs.control_log import COLUMNS
from gcs.flight.payload import PayloadCursor
from gcs.flight.period import DIVERGED_ALTITUDE_ERROR_M, ControlPeriod
from sim_vehicle.physics import S_CRASHED, truth_vector
from sim_vehicle.sensors import noisy_yaw
from sim_vehicle.vehicle import (_OB_ATTITUDE, _OB_CODE, _OB_OFF, _OB_TORQUE, V_C0, V_C1, V_C2, V_HAS_YAW_RATE,
                                 V_MODE, V_THRUST, V_YAW_RATE, SimVehicle, vehicle_advance)

__all__ = ["run_closed_loop", "run_closed_loop_batch", "fly_compiled", "fly_compiled_batch", "CompiledFlight",
           "OUTCOMES"]

# outcome codes of run_closed_loop
OK, CRASHED, DIVERGED, NON_FINITE = 0, 1, 2, 3
OUTCOMES = {OK: "ok", CRASHED: "crashed", DIVERGED: "diverged"}

# log columns (gcs.control_log.COLUMNS), by name: the kernel writes ControlLog.append's row
_C = {name: i for i, name in enumerate(COLUMNS)}
LOG_LEN = len(COLUMNS)
(_T, _H_REF, _H, _E_H, _VH_REF, _VH, _YAW_REF, _YAW, _E_YAW, _X_REF, _X, _Y_REF, _Y, _E_X, _E_Y, _ROLL, _PITCH,
 _S_H, _S_YAW, _V_H, _V_YAW, _THRUST_N, _THRUST_NORM, _ROLL_SP, _PITCH_SP, _YAW_RATE_SP, _TQ_ROLL, _TQ_PITCH,
 _TQ_YAW, _THRUST_SAT, _YAW_SAT, _PAYLOAD) = (
    _C[n] for n in ("t_s", "h_ref_m", "h_m", "e_h_m", "vh_ref_m_s", "vh_m_s", "yaw_ref_rad", "yaw_rad", "e_yaw_rad",
                    "x_ref_m", "x_m", "y_ref_m", "y_m", "e_x_m", "e_y_m", "roll_rad", "pitch_rad", "s_h", "s_yaw",
                    "v_h_m_s2", "v_yaw_rad_s2", "thrust_n", "thrust_norm", "roll_sp_rad", "pitch_sp_rad",
                    "yaw_rate_sp_rad_s", "torque_roll_nm", "torque_pitch_nm", "torque_yaw_nm", "thrust_saturated",
                    "yaw_saturated", "payload_g"))
assert len(_C) == 32  # a new log column must be written by the kernel too

# state estimate fields (StateEstimate order; physics.truth_vector)
_SX, _SY, _SZ, _SVX, _SVY, _SVZ, _SROLL, _SPITCH, _SYAW, _SP, _SQ, _SR = range(12)

# the log columns copied as they are: (log column, index) from the references' grid row, the state
# estimate and the cascade's output (controllers.cascade O_*: the Setpoint's fields after its mode)
_FROM_REF = np.array([[_H_REF, GRID_H], [_VH_REF, GRID_H + 1], [_YAW_REF, GRID_YAW], [_X_REF, GRID_X],
                      [_Y_REF, GRID_Y]], dtype=np.int64)
_FROM_STATE = np.array([[_YAW, _SYAW], [_X, _SX], [_Y, _SY], [_ROLL, _SROLL], [_PITCH, _SPITCH]], dtype=np.int64)
_FROM_OUT = np.array([[_E_H, 12], [_E_YAW, 13], [_E_X, 14], [_E_Y, 15], [_S_H, 16], [_S_YAW, 17], [_V_H, 18],
                      [_V_YAW, 19], [_THRUST_N, 0], [_THRUST_NORM, 1], [_ROLL_SP, 2], [_PITCH_SP, 3],
                      [_YAW_RATE_SP, 5], [_TQ_ROLL, 6], [_TQ_PITCH, 7], [_TQ_YAW, 8]], dtype=np.int64)


@kernel("UniTuple(int64, 3)(float64[::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], "
        "float64[:, ::1], float64[::1], float64[::1], "
        "float64[::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], float64[::1], float64[::1], "
        "float64[::1], int64, int64, int64, float64, float64, "
        "float64[:, ::1], float64[:, ::1], float64[::1], int64, float64[:, ::1], "
        "int64[::1], float64[:, ::1], float64[::1], float64, "
        "int64, float64, float64, float64, float64, float64[:, ::1])", lazy=True)
def run_closed_loop(c, cs, lg, ls, ag, ast, ac, out,
                    s, k, vag, vast, vac, mx, v, rotor, steps, n_phys, ratio, phys_dt, onboard_dt,
                    refs, noise, noise_groups, delay, meas,
                    pay_period, pay_k, pay_g, payload_g,
                    n, dt, torque_mode, metrics_from_s, diverge_m, log):
    """Fly ``n`` control periods of ``dt`` s: the cascade's arrays (``c`` .. ``out``, as
    ``Cascade.step`` passes them to cascade_step), the vehicle's (``s`` .. ``onboard_dt``, as
    ``SimVehicle._advance_compiled`` passes them to vehicle_advance; ``steps`` its physics step
    count, ``n_phys`` physics steps per period), the references on the grid ``refs`` (n, 12;
    ReferenceTrajectory.sample_grid's columns), the sensor noise ``noise`` (n, 12) added to the
    groups flagged in ``noise_groups`` (4), the delay in periods ``delay`` (``meas``: (n, 12)
    scratch for the noisy samples), the payload changes (period index, constants row, grams),
    the initial payload column ``payload_g``, ``torque_mode`` (1: torque setpoints, 0: attitude),
    the divergence test (|e_h| >= ``diverge_m`` from ``metrics_from_s`` on). Writes the log rows
    into ``log`` (n, LOG_LEN). Returns (rows written, outcome code, physics steps)."""
    j = 0  # the next payload change
    n_pay = pay_period.shape[0]
    gp, gv, ga, gr = noise_groups[0] != 0.0, noise_groups[1] != 0.0, noise_groups[2] != 0.0, noise_groups[3] != 0.0
    for i in range(n):
        t = i * dt
        # the payload changes due now (PayloadCursor.due: the last of them wins)
        while j < n_pay and pay_period[j] == i:
            k[:] = pay_k[j]
            payload_g = pay_g[j]
            j += 1
        # measure: the truth, its noise, into the delay line; the sample `delay` periods old
        m = meas[i]
        truth_vector(s, m)
        if gp:
            m[_SX] += noise[i, _SX]
            m[_SY] += noise[i, _SY]
            m[_SZ] += noise[i, _SZ]
        if gv:
            m[_SVX] += noise[i, _SVX]
            m[_SVY] += noise[i, _SVY]
            m[_SVZ] += noise[i, _SVZ]
        if ga:
            m[_SROLL] += noise[i, _SROLL]
            m[_SPITCH] += noise[i, _SPITCH]
            m[_SYAW] = noisy_yaw(m[_SYAW], noise[i, _SYAW])
        if gr:
            m[_SP] += noise[i, _SP]
            m[_SQ] += noise[i, _SQ]
            m[_SR] += noise[i, _SR]
        st = meas[i - delay] if i >= delay else meas[0]
        # the control period (ControlPeriod.tick)
        r = refs[i]
        cascade_step(c, cs, lg, ls, ag, ast, ac, out,
                     st[_SX], st[_SY], st[_SZ], st[_SVX], st[_SVY], st[_SVZ], st[_SROLL], st[_SPITCH], st[_SYAW],
                     st[_SP], st[_SQ], st[_SR],
                     r[GRID_H], r[GRID_H + 1], r[GRID_H + 2], r[GRID_YAW], r[GRID_YAW + 1], r[GRID_YAW + 2],
                     r[GRID_X], r[GRID_X + 1], r[GRID_X + 2], r[GRID_Y], r[GRID_Y + 1], r[GRID_Y + 2], dt)
        e_h = out[12]
        diverged = not (abs(e_h) < diverge_m) and t >= metrics_from_s  # `not <` also catches NaN
        row = log[i]
        row[_T] = t
        for col in range(_FROM_REF.shape[0]):
            row[_FROM_REF[col, 0]] = r[_FROM_REF[col, 1]]
        for col in range(_FROM_STATE.shape[0]):
            row[_FROM_STATE[col, 0]] = st[_FROM_STATE[col, 1]]
        for col in range(_FROM_OUT.shape[0]):
            row[_FROM_OUT[col, 0]] = out[_FROM_OUT[col, 1]]
        row[_H] = -st[_SZ]  # h = -z, climb rate = -vz (ControlLog.append)
        row[_VH] = -st[_SVZ]
        row[_THRUST_SAT] = 1.0 if out[O_THRUST_SAT] != 0.0 else 0.0
        row[_YAW_SAT] = 1.0 if out[O_YAW_SAT] != 0.0 else 0.0
        row[_PAYLOAD] = payload_g
        # the setpoint to the vehicle (SimVehicle.set_attitude_target / set_torque_target)
        thrust = out[1]
        if torque_mode != 0.0:
            a = out[9]
            b = out[10]
            cz = out[11]
            if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(cz) and math.isfinite(thrust)):
                return i + 1, NON_FINITE, steps
            v[V_C0] = -1.0 if a < -1.0 else (1.0 if a > 1.0 else a)
            v[V_C1] = -1.0 if b < -1.0 else (1.0 if b > 1.0 else b)
            v[V_C2] = -1.0 if cz < -1.0 else (1.0 if cz > 1.0 else cz)
            v[V_MODE] = _OB_TORQUE
        else:
            if not (math.isfinite(out[2]) and math.isfinite(out[3]) and math.isfinite(out[4])
                    and math.isfinite(thrust) and math.isfinite(out[5])):
                return i + 1, NON_FINITE, steps
            if v[V_MODE] != _OB_ATTITUDE:
                vast[:, :] = 0.0  # entering the attitude mode resets the onboard loops (_reset_loops)
            v[V_C0] = out[2]
            v[V_C1] = out[3]
            v[V_C2] = out[4]
            v[V_YAW_RATE] = out[5]
            v[V_HAS_YAW_RATE] = 1.0
            v[V_MODE] = _OB_ATTITUDE
        v[V_THRUST] = 0.0 if thrust < 0.0 else (1.0 if thrust > 1.0 else thrust)
        steps = vehicle_advance(s, k, vag, vast, vac, mx, v, rotor, steps, n_phys, ratio, phys_dt, onboard_dt)
        if s[S_CRASHED] != 0.0:
            return i + 1, CRASHED, steps
        if diverged:
            return i + 1, DIVERGED, steps
    return n, OK, steps


@dataclass(frozen=True)
class CompiledFlight:
    """What :func:`fly_compiled` flew: the outcome ("ok", "crashed", "diverged") and the log
    columns (ControlLog.columns' names and values, one row per control period flown)."""

    outcome: str
    columns: dict


def supports(vehicle: SimVehicle) -> bool:
    """Whether the closed loop can fly this vehicle: compiled kernels, an armed vehicle whose
    period is the compiled one (SimVehicle.period_is_compiled; the loop only sends attitude and
    torque setpoints, never the rate mode)."""
    return jit.COMPILED and vehicle.armed and vehicle.period_is_compiled


def _payload_rows(vehicle: SimVehicle, schedule, dt: float, n: int):
    """The payload changes on the control grid: (period indices, constants rows, grams), as the
    stepped loop's PayloadCursor.due hands them out when asked every period. It is asked here only
    at each change's first due period (its own test, t <= i dt + 1e-9): it hands nothing out
    anywhere else."""
    firsts = set()
    for t_s, _g in schedule:
        t_s = float(t_s)
        if not t_s > 0.0:
            continue  # on board from the start (Scenario.payload_g_at(0))
        i = max(0, int(math.floor(t_s / dt)) - 2)
        while not t_s <= i * dt + 1e-9:
            i += 1
        if i < n:
            firsts.add(i)
    cursor = PayloadCursor(schedule, after_s=0.0)
    periods, rows, grams = [], [], []
    for i in sorted(firsts):
        g = cursor.due(i * dt)
        if g is not None:
            periods.append(i)
            rows.append(vehicle.body.constants_with_payload(g / 1000.0))
            grams.append(g)
    k = np.array(rows) if rows else np.zeros((0, len(vehicle.body.constants_array)))
    return np.array(periods, dtype=np.int64), np.ascontiguousarray(k), np.array(grams, dtype=float)


def _kernel_args(period: ControlPeriod, vehicle: SimVehicle, schedule, n: int, dt: float) -> tuple:
    """run_closed_loop's arguments for one flight (the objects' own arrays, the references on the
    grid, the noise drawn, the payload rows), in its order."""
    cascade = period.cascade
    att = cascade.attitude
    body = vehicle.body
    body._prepare(vehicle._phys_dt)
    times = np.arange(n) * dt  # the stepped loop's t = k * dt, bit for bit
    refs = period.scenario.references.sample_grid(times)
    period.clamped_periods += period.envelope.clamp_grid(refs)
    sensors = vehicle.sensors
    noise = sensors.draws(n) if sensors.noisy else np.zeros((n, 12))
    groups = np.array([1.0 if f else 0.0 for f in sensors.noisy_groups]) if sensors.noisy else np.zeros(4)
    pay_period, pay_k, pay_g = _payload_rows(vehicle, schedule, dt, n)
    v = vehicle._v
    v[V_MODE] = _OB_CODE.get(vehicle.mode, _OB_OFF)  # armed (supports)
    rotor = vehicle._rotor
    rotor[:4] = vehicle.rotor_commands_n
    n_phys = int(round(dt * vehicle._rate_hz))
    return (cascade._c, cascade._cs, cascade._lg, cascade._ls, att._ag, att._ast, att._c, cascade._out,
            body._s, body._k, vehicle.attitude._ag, vehicle.attitude._ast, vehicle.attitude._c, vehicle.mixer.constants,
            v, rotor, int(vehicle._steps), n_phys, int(vehicle._ratio), float(vehicle._phys_dt),
            float(vehicle._onboard_dt), refs, noise, groups, int(sensors.delay_samples), np.empty((max(n, 1), 12)),
            pay_period, pay_k, pay_g, float(period.payload_g), int(n), float(dt),
            1.0 if cascade.mode is SetpointMode.TORQUE else 0.0, float(period._metrics_from_s),
            DIVERGED_ALTITUDE_ERROR_M, np.empty((n, LOG_LEN)))


_LOG_ARG = 35  # index of ``log`` in run_closed_loop's arguments
_PAY_ARGS = (26, 27, 28)  # pay_period, pay_k, pay_g: padded to the batch's longest schedule


def _flown(log: np.ndarray, rows: int, code: int) -> CompiledFlight | None:
    if code == NON_FINITE:
        return None
    log = log[:rows]
    return CompiledFlight(OUTCOMES[code], {name: log[:, i] for i, name in enumerate(COLUMNS)})


def fly_compiled(period: ControlPeriod, vehicle: SimVehicle, schedule, n: int, dt: float) -> CompiledFlight | None:
    """Fly ``n`` periods of ``dt`` s of ``period``'s scenario on ``vehicle`` in one kernel call:
    what ``gcs.simulate``'s stepped loop flies, or None where the vehicle is not supported (see
    the module docstring) or a setpoint was not finite (fly the stepped loop on fresh objects:
    it raises the vehicle's ValueError). ``period`` and ``vehicle`` are used up: their arrays
    hold the final state, their Python-side bookkeeping does not."""
    if not supports(vehicle):
        return None
    args = _kernel_args(period, vehicle, schedule, n, dt)
    rows, code, steps = run_closed_loop(*args)
    vehicle._steps = steps
    return _flown(args[_LOG_ARG], rows, code)


def fly_compiled_batch(flights, n: int, dt: float) -> list[CompiledFlight | None]:
    """:func:`fly_compiled` for each ``(period, vehicle, schedule)`` of ``flights``, all flown in
    one call of run_closed_loop_batch (``n`` periods of ``dt`` s each): the same flights, the same
    None where one is not supported or stopped on a non-finite setpoint. The flights' arrays are
    stacked into the batch's (the objects are used up and do not see the final state)."""
    out: list[CompiledFlight | None] = [None] * len(flights)
    index = [i for i, (_p, vehicle, _s) in enumerate(flights) if supports(vehicle)]
    if not index:
        return out
    per = [_kernel_args(*flights[i], n, dt) for i in index]
    longest = max(len(a[_PAY_ARGS[0]]) for a in per)
    stacked = []
    for j in range(len(per[0])):
        column = [a[j] for a in per]
        if j in _PAY_ARGS:
            fill = -1 if j == _PAY_ARGS[0] else 0.0
            column = [np.concatenate([c, np.full((longest - len(c),) + c.shape[1:], fill, dtype=c.dtype)])
                      for c in column]
        stacked.append(np.ascontiguousarray(np.stack(column)) if isinstance(column[0], np.ndarray)
                       else np.array(column, dtype=np.int64 if isinstance(column[0], int) else float))
    result = np.zeros((len(index), 3), dtype=np.int64)
    run_closed_loop_batch(*stacked, result)
    log = stacked[_LOG_ARG]
    for row, i in enumerate(index):
        out[i] = _flown(log[row], int(result[row, 0]), int(result[row, 1]))
    return out


@kernel("void(" + ", ".join(["float64[:, ::1]"] * 2 + ["float64[:, :, ::1]"] * 4 + ["float64[:, ::1]"] * 2
                            + ["float64[:, ::1]"] * 2 + ["float64[:, :, ::1]"] * 2 + ["float64[:, ::1]"] * 4
                            + ["int64[::1]"] * 3 + ["float64[::1]"] * 2 + ["float64[:, :, ::1]"] * 2
                            + ["float64[:, ::1]", "int64[::1]", "float64[:, :, ::1]", "int64[:, ::1]",
                               "float64[:, :, ::1]", "float64[:, ::1]", "float64[::1]", "int64[::1]"]
                            + ["float64[::1]"] * 4 + ["float64[:, :, ::1]", "int64[:, ::1]"]) + ")", lazy=True)
def run_closed_loop_batch(c, cs, lg, ls, ag, ast, ac, out, s, k, vag, vast, vac, mx, v, rotor, steps, n_phys, ratio,
                          phys_dt, onboard_dt, refs, noise, noise_groups, delay, meas, pay_period, pay_k, pay_g,
                          payload_g, n, dt, torque_mode, metrics_from_s, diverge_m, log, result):
    """run_closed_loop for each of N flights in one call: every argument stacked along a first
    axis of length N (row i: flight i's own; the payload arrays padded with period -1, which is
    never due). ``result[i]``: flight i's (rows written, outcome code, physics steps)."""
    for i in range(c.shape[0]):
        rows, code, st = run_closed_loop(
            c[i], cs[i], lg[i], ls[i], ag[i], ast[i], ac[i], out[i], s[i], k[i], vag[i], vast[i], vac[i], mx[i],
            v[i], rotor[i], steps[i], n_phys[i], ratio[i], phys_dt[i], onboard_dt[i], refs[i], noise[i],
            noise_groups[i], delay[i], meas[i], pay_period[i], pay_k[i], pay_g[i], payload_g[i], n[i], dt[i],
            torque_mode[i], metrics_from_s[i], diverge_m[i], log[i])
        result[i, 0] = rows
        result[i, 1] = code
        result[i, 2] = st
