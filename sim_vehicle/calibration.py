"""PX4's sensor calibrations (MAV_CMD_PREFLIGHT_CALIBRATION) as a pure state machine stepped with
simulated time: the commander's gyro, accelerometer, magnetometer and level routines
(PX4 v1.15 src/modules/commander: Commander.cpp, gyro_calibration.cpp, accelerometer_calibration.cpp,
calibration_routines.cpp, mag_calibration.cpp, level_calibration.cpp), with the STATUSTEXTs QGC and
MAVSDK parse (calibration_messages.h: "[cal] calibration started: 2 gyro", "[cal] progress <40>",
"[cal] down orientation detected", "[cal] calibration done: gyro", "[cal] calibration failed: ...",
"[cal] calibration cancelled") in PX4's order.

No MAVLink, no clock: ``command(t_s, params, armed)`` answers the command (MAV_RESULT), ``step(sample)``
feeds one IMU sample per control period, ``events`` collects (severity, text) for STATUSTEXT and
``pop_results()`` the parameters a finished calibration writes (where PX4 writes them: CAL_GYRO0_*,
CAL_ACC0_*, CAL_MAG0_*, SENS_BOARD_X_OFF / Y_OFF).

As PX4:
- ACCEPTED, or TEMPORARILY_REJECTED while armed or while a calibration runs (a new one is then
  refused, "command denied during calibration: 241"); param1..6 all zero cancels a running one
  ("[cal] calibration cancelled"), and is ACCEPTED with nothing to do when none runs.
- Gyro: 250 samples' mean is the offset; the median of the last 9 samples differing from it by more
  than 0.6 deg/s is motion ("motion, retrying.."), 20 tries, then "ERROR: Motion during calibration"
  and failed.
- Accelerometer: six sides (calibrate_from_orientation: "[cal] pending: ...", still detection with
  PX4's EMA dispersion thresholds and 1.3 s rest, "... orientation detected", the side's mean,
  "... side done, rotate to a different side"); offsets from opposite sides, scales from the
  inverse of the offset-free readings (PX4's formula). A vehicle never still for 90 s fails
  ("[cal] calibration failed: reading sensor").
- Magnetometer: the six sides again with lenient still detection; on each side "[cal] Rotate
  vehicle", a rotation of 0.5 rad detected by the gyro (else "Failed: This calibration requires
  rotation."), 40 points with "[cal] <side> side calibration: progress <n>"; a sphere fit gives the
  offsets and radius (0.2..0.7 gauss, else "Retry calibration (...)").
- Level: 0.5 s of attitude, motion (roll or pitch spread > 0.5 deg) retried up to 50 times; the mean
  roll and pitch (deg) become SENS_BOARD_X_OFF / Y_OFF; "excess roll/pitch angle" above 0.8 rad.

Emulator choices (module constants / :class:`CalibrationTiming`): PX4 counts sensor samples, the
emulator times its windows (gyro 2 s, 1.5 s per accelerometer side, 40 magnetometer points over 2 s
per side, level PX4's 0.5 s). The accelerometer and magnetometer need a person to turn the vehicle:
:class:`~sim_vehicle.calibration_person.CalibrationPerson` plays that person. A cancel acts at once
(PX4 checks between steps; its commander also answers TEMPORARILY_REJECTED before the routine's
ACCEPTED: the emulator sends the one ACCEPTED). PX4 stays busy 0.6 s after "done" (letting its log
queue drain); the emulator sends its texts at once and is free at once, so a client starting the
next calibration on "done" (MAVSDK's example) is not refused. A detection timeout fails at once
(PX4 retries it five times). The emulated sensors have no bias or misalignment, so the results are
what the emulator's (noisy) sensors measure: offsets near 0, scales near 1. They are written, not
applied to the readings. Baro, RC, airspeed, ESC, temperature and quick calibrations: UNSUPPORTED.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Generator, Iterable

import numpy as np

from sim_vehicle.calibration_person import SIDE_DIRECTIONS, CalibrationPerson, ImuSample, Vec3
from sim_vehicle.personality.common import CommandResult, Severity

__all__ = ["CalibrationKind", "CalibrationTiming", "Px4Calibration", "calibration_request", "is_cancel",
           "CALIBRATION_PARAM_DEFAULTS", "STARTED", "DONE", "FAILED", "CANCELLED", "PROGRESS"]

# calibration_messages.h (QGC's and MAVSDK's parsers depend on these exact strings)
STARTED = "[cal] calibration started: 2 {}"
DONE = "[cal] calibration done: {}"
FAILED = "[cal] calibration failed: {}"
CANCELLED = "[cal] calibration cancelled"
PROGRESS = "[cal] progress <{}>"
DETECTED = "[cal] {} orientation detected"
SIDE_DONE = "[cal] {} side done, rotate to a different side"
SENSOR_ERROR = "[cal] calibration failed: reading sensor"

G = 9.80665  # CONSTANTS_ONE_G, m/s^2
CMD_PREFLIGHT_CALIBRATION = 241
# detect_orientation_str's order (the "[cal] pending:" list)
_ORIENTATIONS = ("back", "front", "left", "right", "up", "down")
# PX4 SITL's simulated sensors' device ids (CAL_*_ID), priorities (DEFAULT_PRIORITY) and internal ROT -1
_GYRO_ID = _ACC_ID = 1310988
_MAG_ID = 197388
_PRIO = 50
# parameters the calibrations write, with PX4 SITL's boot values (calibrated, identity)
CALIBRATION_PARAM_DEFAULTS: dict[str, float] = {
    "CAL_GYRO0_ID": _GYRO_ID, "CAL_GYRO0_PRIO": _PRIO, "CAL_GYRO0_ROT": -1,
    **{f"CAL_GYRO0_{a}OFF": 0.0 for a in "XYZ"},
    "CAL_ACC0_ID": _ACC_ID, "CAL_ACC0_PRIO": _PRIO, "CAL_ACC0_ROT": -1,
    **{f"CAL_ACC0_{a}OFF": 0.0 for a in "XYZ"}, **{f"CAL_ACC0_{a}SCALE": 1.0 for a in "XYZ"},
    "CAL_MAG0_ID": _MAG_ID, "CAL_MAG0_PRIO": _PRIO, "CAL_MAG0_ROT": -1,
    **{f"CAL_MAG0_{a}OFF": 0.0 for a in "XYZ"}, **{f"CAL_MAG0_{a}SCALE": 1.0 for a in "XYZ"},
    **{f"CAL_MAG0_{a}ODIAG": 0.0 for a in "XYZ"},
    "SENS_BOARD_X_OFF": 0.0, "SENS_BOARD_Y_OFF": 0.0,
}


class CalibrationKind(enum.Enum):
    """The calibrations emulated (the value is PX4's sensor name in its texts)."""

    GYRO = "gyro"
    ACCEL = "accel"
    MAG = "mag"
    LEVEL = "level"


@dataclass(frozen=True, slots=True)
class CalibrationTiming:
    """The emulator's windows (s) where PX4 counts samples, and PX4's own limits.

    gyro_s: one gyro try (PX4: 250 samples). accel_side_s: one side's mean (PX4: 750 samples).
    mag_side_s, mag_points: points collected per side while rotating (PX4: 40 within 7 s).
    level_s: one level try (PX4: 0.5 s). detect_timeout_s: no rest for this long fails (PX4: 90 s).
    mag_rotation_timeout_s: no 0.5 rad rotation within this long fails (PX4: 5 x 7 s).
    """

    gyro_s: float = 2.0
    accel_side_s: float = 1.5
    mag_side_s: float = 2.0
    mag_points: int = 40
    level_s: float = 0.5
    detect_timeout_s: float = 90.0
    mag_rotation_timeout_s: float = 35.0


def _as_int(v: float) -> int:
    """A command param as PX4's (int) cast; NaN (unused) as 0."""
    return int(v) if math.isfinite(v) else 0


def is_cancel(p: tuple) -> bool:
    """param1..6 all zero: cancel a running calibration (calibrate_cancel_check)."""
    return all(_as_int(v) == 0 for v in p[:6])


def calibration_request(p: tuple) -> CalibrationKind | CommandResult:
    """What MAV_CMD_PREFLIGHT_CALIBRATION asks for, in the commander's order: a calibration, or the
    result of a request with nothing emulated to run (ACCEPTED: param4 = 0, "RC calibration ended";
    UNSUPPORTED: the calibrations not emulated)."""
    p1, p2, p3, p4, p5, p6, p7 = (_as_int(v) for v in p[:7])
    if p1 == 1:
        return CalibrationKind.GYRO
    if 3 in (p1, p5, p7) or p3 == 1 or p4 in (1, 2):  # temperature, baro, RC
        return CommandResult.UNSUPPORTED
    if p2 == 1:
        return CalibrationKind.MAG
    if p5 == 1:
        return CalibrationKind.ACCEL
    if p5 == 2:
        return CalibrationKind.LEVEL
    if p5 == 4 or p6 in (1, 2) or p7 == 1:  # quick accel, airspeed, ESC
        return CommandResult.UNSUPPORTED
    return CommandResult.ACCEPTED if p4 == 0 else CommandResult.UNSUPPORTED


_Task = Generator[None, ImuSample, None]


class _Failed(Exception):
    """A calibration step failed (its texts already sent)."""


class Px4Calibration:
    """One vehicle's calibration worker (PX4's commander WorkerThread for the calibrations).

    ``busy`` while one runs; ``person`` turns the vehicle for the six-side calibrations.
    """

    __slots__ = ("timing", "person", "events", "_task", "_t", "_results", "_pending")

    def __init__(self, timing: CalibrationTiming = CalibrationTiming(),
                 person: CalibrationPerson | None = None) -> None:
        self.timing = timing
        self.person = person if person is not None else CalibrationPerson()
        self.events: list[tuple[Severity, str]] = []
        self._task: _Task | None = None
        self._t = 0.0
        self._results: dict[str, float] = {}
        self._pending: dict[str, float] = {}  # written on success only

    @property
    def busy(self) -> bool:
        return self._task is not None

    # ---- the command ----------------------------------------------------------------------
    def command(self, t_s: float, p: tuple, armed: bool) -> CommandResult:
        """MAV_CMD_PREFLIGHT_CALIBRATION with params ``p`` (param1..7) at sim time ``t_s``."""
        if self.busy:
            if is_cancel(p):
                self.cancel(t_s)
                return CommandResult.ACCEPTED
            self._say(Severity.CRITICAL, f"command denied during calibration: {CMD_PREFLIGHT_CALIBRATION}")
            return CommandResult.TEMPORARILY_REJECTED
        if armed:
            return CommandResult.TEMPORARILY_REJECTED
        what = calibration_request(p)
        if isinstance(what, CommandResult):
            return what
        self.start(t_s, what)
        return CommandResult.ACCEPTED

    def start(self, t_s: float, kind: CalibrationKind) -> None:
        """Start ``kind`` now (its "started" text is raised at once)."""
        self._t = t_s
        self._pending = {}
        routine = {CalibrationKind.GYRO: self._gyro, CalibrationKind.ACCEL: self._accel,
                   CalibrationKind.MAG: self._mag, CalibrationKind.LEVEL: self._level}[kind]
        self._task = self._run(routine)
        next(self._task)

    def cancel(self, t_s: float) -> None:
        """Stop the running calibration ("[cal] calibration cancelled"); nothing is written."""
        if self._task is not None:
            self._task.close()
            self._task = None
            self._t = t_s
            self._say(Severity.CRITICAL, CANCELLED)

    def step(self, sample: ImuSample) -> None:
        """One IMU sample (sim time ``sample.t_s``) for the running calibration, if any."""
        if self._task is None:
            return
        self._t = sample.t_s
        try:
            self._task.send(self.person.view(sample))
        except StopIteration:
            self._task = None

    def pop_results(self) -> dict[str, float]:
        """The parameters the calibrations finished since the last call wrote (name -> value)."""
        out, self._results = self._results, {}
        return out

    # ---- plumbing -------------------------------------------------------------------------
    def _say(self, severity: Severity, text: str) -> None:
        self.events.append((severity, text))
        self.person.hear(self._t, text)

    def _info(self, text: str) -> None:
        self._say(Severity.INFO, text)

    def _critical(self, text: str) -> None:
        self._say(Severity.CRITICAL, text)

    def _run(self, routine) -> _Task:
        """The routine, its parameters kept only if it succeeds. start() runs it to its first
        wait, so its first texts are raised with the command (sent after the ACK)."""
        try:
            yield from routine()
        except _Failed:
            return
        self._results.update(self._pending)

    def _wait(self, dt_s: float) -> Generator[None, ImuSample, None]:
        """px4_usleep: let ``dt_s`` of sim time pass (the samples meanwhile are not read)."""
        end = self._t + dt_s
        while self._t < end - 1e-9:
            yield

    def _collect(self, dt_s: float) -> Generator[None, ImuSample, list[ImuSample]]:
        """The samples of the next ``dt_s``."""
        end = self._t + dt_s
        out: list[ImuSample] = []
        while True:
            s = yield
            out.append(s)
            if s.t_s >= end - 1e-9:
                return out

    # ---- gyro (gyro_calibration.cpp) ------------------------------------------------------
    def _gyro(self) -> _Task:
        self._info(STARTED.format("gyro"))
        offset: Vec3 | None = None
        for _ in range(20):  # PX4's max_tries
            offset = yield from self._gyro_try()
            if offset is not None:
                break
            self._critical("motion, retrying..")
        if offset is None:
            self._critical("ERROR: Motion during calibration")
            self._critical(FAILED.format("gyro"))
            raise _Failed
        self._pending.update({"CAL_GYRO0_ID": _GYRO_ID, "CAL_GYRO0_PRIO": _PRIO, "CAL_GYRO0_ROT": -1})
        self._pending.update({f"CAL_GYRO0_{a}OFF": v for a, v in zip("XYZ", offset)})
        self._info(DONE.format("gyro"))

    def _gyro_try(self) -> Generator[None, ImuSample, Vec3 | None]:
        """One try: the mean rates (rad/s), or None on motion (median of the last 9 off the mean)."""
        t0, dur = self._t, self.timing.gyro_s
        sums = [0.0, 0.0, 0.0]
        last9: deque[Vec3] = deque(maxlen=9)  # MedianFilter<float, 9>
        n, shown = 0, -10
        while True:
            s = yield
            n += 1
            for i in range(3):
                sums[i] += s.gyro_rad_s[i]
            last9.append(s.gyro_rad_s)
            progress = min(100, int(100.0 * (s.t_s - t0) / dur + 1e-6)) // 10 * 10
            if progress > shown:
                shown = progress
                self._info(PROGRESS.format(progress))
            if progress >= 100:
                break
        mean = (sums[0] / n, sums[1] / n, sums[2] / n)
        medians = [sorted(v[i] for v in last9)[len(last9) // 2] for i in range(3)]
        maxoff = math.radians(0.6)
        if not all(math.isfinite(m) for m in mean) or any(abs(md - m) > maxoff for md, m in zip(medians, mean)):
            return None
        return mean

    # ---- six sides (calibration_routines.cpp) ---------------------------------------------
    def _from_orientation(self, worker, lenient: bool) -> Generator[None, ImuSample, None]:
        """calibrate_from_orientation: every side once, each handed to ``worker(side)``."""
        done: set[str] = set()
        failures = 0
        while len(done) < len(_ORIENTATIONS):
            if failures > 4:
                self._critical(FAILED.format("timeout: no motion"))
                raise _Failed
            self._info("[cal] pending: " + " ".join(o for o in _ORIENTATIONS if o not in done))
            yield from self._wait(0.02)
            self._info("[cal] hold vehicle still on a pending side")
            yield from self._wait(0.02)
            side = yield from self._detect_orientation(lenient)
            if side is None:
                failures += 1
                self._info("[cal] detected motion, hold still...")
                yield from self._wait(0.02)
                continue
            if side in done:
                failures += 1
                self._info(f"[cal] {side} side already completed")
                yield from self._wait(0.02)
                continue
            for _ in range(2):
                self._info(DETECTED.format(side))
                yield from self._wait(0.02)
            failures = 0
            yield from worker(side)
            for _ in range(2):
                self._info(SIDE_DONE.format(side))
                yield from self._wait(0.02)
            done.add(side)
            yield from self._wait(0.2)

    def _detect_orientation(self, lenient: bool) -> Generator[None, ImuSample, str | None]:
        """detect_orientation: wait for rest (EMA dispersion below the threshold for the still
        time), then the side the mean specific force points to; None for no side."""
        ema = [0.0, 0.0, 0.0]
        disp = [0.0, 0.0, 0.0]
        thr2 = (0.25 * (3.0 if lenient else 1.0)) ** 2
        still_s = 0.5 if lenient else 1.3
        t_prev = self._t
        t_timeout = self._t + self.timing.detect_timeout_s
        t_still: float | None = None
        while True:
            s = yield
            t = s.t_s
            w = (t - t_prev) / 0.5  # ema_len 0.5 s
            t_prev = t
            for i in range(3):
                d = s.accel_m_s2[i] - ema[i]
                ema[i] += d * w
                disp[i] = max(disp[i] * (1.0 - w), min(d * d, thr2 * 8.0))
            if max(disp) < thr2:
                if t_still is None:
                    self._info("[cal] detected rest position, hold still...")
                    t_still, t_timeout = t, t + self.timing.detect_timeout_s
                elif t > t_still + still_s:
                    break
            elif max(disp) > thr2 * 4.0 and t_still is not None:
                self._info("[cal] detected motion, hold still...")
                yield from self._wait(0.2)
                t_prev = self._t
                t_still = None
            if t > t_timeout:
                self._critical(SENSOR_ERROR)
                raise _Failed
        for side, (x, y, z) in SIDE_DIRECTIONS.items():
            if abs(ema[0] - x * G) < 5.0 and abs(ema[1] - y * G) < 5.0 and abs(ema[2] - z * G) < 5.0:
                return side
        self._critical("ERROR: invalid orientation")
        return None

    # ---- accelerometer (accelerometer_calibration.cpp) --------------------------------------
    def _accel(self) -> _Task:
        self._info(STARTED.format("accel"))
        refs: dict[str, Vec3] = {}
        try:
            yield from self._from_orientation(lambda side: self._accel_side(side, refs), lenient=False)
        except _Failed:
            self._critical(FAILED.format("accel"))
            raise
        offset, scale = accel_offset_scale(refs)
        self._pending.update({"CAL_ACC0_ID": _ACC_ID, "CAL_ACC0_PRIO": _PRIO, "CAL_ACC0_ROT": -1})
        self._pending.update({f"CAL_ACC0_{a}OFF": v for a, v in zip("XYZ", offset)})
        self._pending.update({f"CAL_ACC0_{a}SCALE": v for a, v in zip("XYZ", scale)})
        self._info(DONE.format("accel"))

    def _accel_side(self, side: str, refs: dict[str, Vec3]) -> Generator[None, ImuSample, None]:
        self._info(f"[cal] Hold still, measuring {side} side")
        samples = yield from self._collect(self.timing.accel_side_s)
        n = len(samples)
        ref = tuple(sum(s.accel_m_s2[i] for s in samples) / n for i in range(3))
        axis = next(i for i in range(3) if SIDE_DIRECTIONS[side][i])
        if ref[axis] * SIDE_DIRECTIONS[side][axis] < 0.0:  # the side's axis reads the wrong sign
            self._say(Severity.EMERGENCY, f"[cal] accel 0 invalid {'XYZ'[axis]}-axis, check rotation")
            raise _Failed
        refs[side] = ref  # type: ignore[assignment]
        self._info(f"[cal] {side} side result: [{ref[0]:.3f} {ref[1]:.3f} {ref[2]:.3f}]")
        # PX4's own arithmetic: 17 per side, so 102 after the sixth (MAVSDK shows that one as a text)
        self._info(PROGRESS.format(17 * len(refs)))

    # ---- magnetometer (mag_calibration.cpp) -----------------------------------------------
    def _mag(self) -> _Task:
        self._info(STARTED.format("mag"))
        points: list[Vec3] = []
        sides_done = [0]
        try:
            yield from self._from_orientation(lambda side: self._mag_side(side, points, sides_done), lenient=True)
            centre, radius = sphere_fit(points)
            if not (all(math.isfinite(c) for c in centre) and math.isfinite(radius)):
                self._say(Severity.EMERGENCY, "Retry calibration (sphere NaN, 0)")
                raise _Failed
            if not 0.2 <= radius < 0.7:
                self._say(Severity.EMERGENCY, f"Retry calibration (mag 0 sphere radius invalid {radius:.3f})")
                raise _Failed
        except _Failed:
            self._critical(FAILED.format("mag"))
            raise
        if any(abs(c) > 1.3 for c in centre):
            self._critical("Warning: mag 0 with large offsets")
        self._pending.update({"CAL_MAG0_ID": _MAG_ID, "CAL_MAG0_PRIO": _PRIO, "CAL_MAG0_ROT": -1})
        self._pending.update({f"CAL_MAG0_{a}OFF": v for a, v in zip("XYZ", centre)})
        # a sphere (no soft-iron error in the emulated magnetometer): unit scale, no cross terms
        self._pending.update({f"CAL_MAG0_{a}SCALE": 1.0 for a in "XYZ"})
        self._pending.update({f"CAL_MAG0_{a}ODIAG": 0.0 for a in "XYZ"})
        yield from self._wait(0.2)
        self._info(PROGRESS.format(100))
        yield from self._wait(0.02)
        self._info(DONE.format("mag"))

    def _mag_side(self, side: str, points: list[Vec3], sides_done: list[int]) -> Generator[None, ImuSample, None]:
        """mag_calibration_worker: wait for a rotation, then collect the side's points."""
        n_sides, per_side = len(_ORIENTATIONS), self.timing.mag_points
        self._info("[cal] Rotate vehicle")
        deadline = self._t + self.timing.mag_rotation_timeout_s
        integral = [0.0, 0.0, 0.0]
        t_prev: float | None = None
        while all(abs(v) < 0.5 for v in integral):  # gyro_int_thresh_rad
            s = yield
            if s.t_s > deadline:
                self._critical("Failed: This calibration requires rotation.")
                raise _Failed
            if t_prev is not None:
                for i in range(3):
                    integral[i] += s.gyro_rad_s[i] * (s.t_s - t_prev)
            t_prev = s.t_s
        done_pct = 100 * sides_done[0] // n_sides  # progress_percentage, truncated as PX4's unsigned
        last = done_pct
        every = self.timing.mag_side_s / per_side
        for k in range(1, per_side + 1):
            s = (yield from self._collect(every))[-1]
            points.append(s.mag_gauss)
            pct = done_pct + (100 // n_sides) * k // per_side
            if pct != last:
                self._info(f"[cal] {side} side calibration: progress <{pct}>")
                last = pct
        self._info(SIDE_DONE.format(side))
        sides_done[0] += 1
        yield from self._wait(0.02)
        self._info(PROGRESS.format(100 * sides_done[0] // n_sides))

    # ---- level (level_calibration.cpp) ----------------------------------------------------
    def _level(self) -> _Task:
        self._info(STARTED.format("level"))
        had_motion, roll, pitch = True, 0.0, 0.0
        for _ in range(50):
            t0, last = self._t, -100
            lo, hi = [math.inf, math.inf], [-math.inf, -math.inf]
            total, n = [0.0, 0.0], 0
            while self._t - t0 < self.timing.level_s:
                s = yield
                progress = int(100.0 * (s.t_s - t0) / self.timing.level_s)
                if progress >= last + 20:
                    self._info(PROGRESS.format(min(progress, 100)))
                    last = progress
                for i, a in enumerate((s.roll_rad, s.pitch_rad)):
                    lo[i], hi[i] = min(lo[i], a), max(hi[i], a)
                    total[i] += a
                n += 1
            roll, pitch = total[0] / n, total[1] / n
            if hi[0] - lo[0] < math.radians(0.5) and hi[1] - lo[1] < math.radians(0.5):
                had_motion = False
                break
        self._info(PROGRESS.format(100))
        reason = ("motion during calibration" if had_motion else "excess roll angle" if abs(roll) > 0.8
                  else "excess pitch angle" if abs(pitch) > 0.8 else "")
        if reason:
            self._critical(reason)
            self._critical(FAILED.format("level"))
            raise _Failed
        self._pending.update({"SENS_BOARD_X_OFF": math.degrees(roll), "SENS_BOARD_Y_OFF": math.degrees(pitch)})
        self._info(DONE.format("level"))


def accel_offset_scale(refs: dict[str, Vec3]) -> tuple[Vec3, Vec3]:
    """PX4's six-side result: offset per axis = mean of the two sides along it; scale = the diagonal
    of g times the inverse of the offset-free tail-down, left and upside-down readings."""
    x = (refs["back"][0] + refs["front"][0]) * 0.5
    y = (refs["left"][1] + refs["right"][1]) * 0.5
    z = (refs["up"][2] + refs["down"][2]) * 0.5
    off = np.array([x, y, z])
    a = np.array([np.array(refs[s]) - off for s in ("back", "left", "up")])
    t = np.linalg.inv(a) * G
    return (x, y, z), (float(t[0, 0]), float(t[1, 1]), float(t[2, 2]))


def sphere_fit(points: Iterable[Vec3]) -> tuple[Vec3, float]:
    """Least-squares sphere through ``points``: (centre, radius), from |p|^2 = 2 c.p + (r^2 - |c|^2)."""
    p = np.asarray(list(points), dtype=float)
    if len(p) < 4:
        return (math.nan, math.nan, math.nan), math.nan
    a = np.hstack([2.0 * p, np.ones((len(p), 1))])
    b = np.einsum("ij,ij->i", p, p)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:3]
    r2 = sol[3] + float(c @ c)
    return (float(c[0]), float(c[1]), float(c[2])), math.sqrt(r2) if r2 > 0 else math.nan
