"""Task matrices of ``fxt campaign``: plain data, built once, the same for every executor.

A campaign is a tuple of task specs. A ``FlightTask`` flies one scenario with one controller on
one (possibly perturbed) plant; a ``ReachingTask`` integrates the sampled, lagged comparison
system of the fixed-time evidence from one initial sliding variable. Both are frozen, picklable
and fully determine their result (``gcs.campaign.tasks.run_task``): the seed is part of the spec,
so a local process pool and a Dask cluster give identical rows.

Presets (``build_preset``):

* ``paper``: controllers {FxT-sat, FxT-sgn, PID tuned, PID matched} x payload {0, 10, 20, 30 g} x
  {paper protocol, raw step, C^2 step, 0.2 Hz and 0.5 Hz sinusoids, yaw step}, payload attach and
  drop of 10/20/30 g in hover, noisy sinusoids (chattering with sensor noise), a PID tuning check
  on a stated cost, and the fixed-time evidence (comparison system and full plant).
* ``robustness``: one-at-a-time sweeps of motor lag, measurement delay, thrust limit, yaw inertia,
  yaw torque coefficient and sensor noise, on a raw step, a 30 g attach and a yaw step.
* ``smoke``: a reduced ``paper`` (two controllers, two payloads, short runs) for tests.

``--monte-carlo N`` adds N joint samples of the robustness ranges (the same N plants for every
controller: common random numbers, so differences are the controllers').
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CONTROLLER_LABELS", "PAPER_CONTROLLERS", "PAYLOADS_G", "PLANT_KEYS", "PRESETS", "FlightBatch", "FlightTask",
    "Preset", "ReachingTask", "ROBUSTNESS_RANGES", "build_preset", "monte_carlo_tasks",
]

PAPER_CONTROLLERS: tuple[str, ...] = ("fxt", "fxt-sgn", "pid", "pid-matched")
CONTROLLER_LABELS: dict[str, str] = {
    "fxt": "FxT-sat", "fxt-sgn": "FxT-sgn", "fxt-sigmoid": "FxT-sigmoid", "pid": "PID tuned",
    "pid-matched": "PID matched",
}
PAYLOADS_G: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0)
PRESETS: tuple[str, ...] = ("paper", "robustness", "smoke")

# Plant perturbations a FlightTask may carry (name -> meaning); None/1.0 = the nominal Mambo.
PLANT_KEYS: dict[str, str] = {
    "motor_tau_s": "first-order motor lag (s); nominal 0.020",
    "delay_samples": "measurement delay in control periods; nominal 1",
    "max_thrust_x_hover": "thrust limit as a multiple of the 69 g hover thrust; nominal 1.93",
    "jzz_scale": "true yaw inertia / nominal (the controller keeps the nominal)",
    "torque_coeff_scale": "true rotor torque coefficient / nominal",
}

# Robustness ranges (control-spec §5.8): (low, high) for the Monte Carlo, sweep values below.
ROBUSTNESS_RANGES: dict[str, tuple[float, float]] = {
    "motor_tau_s": (0.010, 0.040),
    "delay_samples": (0, 3),
    "max_thrust_x_hover": (1.3, 2.5),
    "jzz_scale": (0.7, 1.3),
    "torque_coeff_scale": (0.7, 1.3),
    "noise_scale": (0.0, 2.0),
}
SWEEPS: dict[str, tuple[float, ...]] = {
    "motor_tau_s": (0.010, 0.020, 0.030, 0.040),
    "delay_samples": (0, 1, 2, 3),
    "max_thrust_x_hover": (1.3, 1.6, 2.2, 2.5),
    "jzz_scale": (0.7, 0.85, 1.15, 1.3),
    "torque_coeff_scale": (0.7, 0.85, 1.15, 1.3),
    "noise_scale": (0.0, 0.5, 1.0, 2.0),
}
NOMINAL_PLANT: dict[str, float] = {
    "motor_tau_s": 0.020, "delay_samples": 1, "max_thrust_x_hover": 4 * 0.3266 / (0.069 * 9.81),
    "jzz_scale": 1.0, "torque_coeff_scale": 1.0, "noise_scale": 0.0,
}


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class FlightTask:
    """One closed-loop flight (in process, or over MAVLink with ``transport="mavlink"``).

    scenario: a built-in scenario name, or the JSON text of a scenario object (derived scenarios).
    family: the row's scenario label ("paper", "step", "payload-attach", ...).
    payload_g: the payload the row is filed under (g). payload_schedule: replaces the scenario's
        ((t_s, g), ...) when given. duration_s: replaces the scenario's duration when given.
    seed, noise_scale: SimConfig seed and NoiseConfig.scaled(noise_scale) (0: no noise).
    plant: ((key, value), ...) with keys of PLANT_KEYS (the plant changes, the controller's
        nominal model does not, except the thrust/torque wire scales the vehicle publishes).
    pid_pole: altitude PID poles (l + p)^3 (rad/s) instead of the tuned (l + 9)^3 (tuning check).
    keep_trace: return the control-loop log columns for figures.
    tags: ((key, value), ...) copied into the row verbatim (sweep parameter, sample index, ...).
    """

    task_id: str
    group: str
    family: str
    scenario: str
    controller: str = "fxt"
    setpoint: str = "attitude"
    payload_g: float = 0.0
    payload_schedule: tuple[tuple[float, float], ...] | None = None
    duration_s: float | None = None
    seed: int = 0
    noise_scale: float = 0.0
    plant: tuple[tuple[str, float], ...] = ()
    pid_pole: float | None = None
    keep_trace: bool = False
    transport: str = "inprocess"
    tags: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        _require(isinstance(self.task_id, str) and bool(self.task_id), "task_id must be a non-empty string")
        _require(self.controller in CONTROLLER_LABELS, f"unknown controller {self.controller!r}")
        _require(self.setpoint in ("attitude", "torque"), f"setpoint must be attitude or torque, got {self.setpoint!r}")
        _require(self.transport in ("inprocess", "mavlink"), f"transport must be inprocess or mavlink")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an integer >= 0, got {self.seed!r}")
        _require(_finite(self.noise_scale) and self.noise_scale >= 0, f"noise_scale must be >= 0")
        _require(_finite(self.payload_g) and self.payload_g >= 0, f"payload_g must be >= 0")
        for key, value in self.plant:
            _require(key in PLANT_KEYS, f"unknown plant key {key!r} (known: {', '.join(PLANT_KEYS)})")
            _require(_finite(value) and value >= 0, f"plant {key} must be a finite number >= 0, got {value!r}")
        if self.pid_pole is not None:
            _require(_finite(self.pid_pole) and self.pid_pole > 0, "pid_pole must be > 0 rad/s")
        if self.transport == "mavlink":
            _require(not self.plant and self.noise_scale == 0 and self.pid_pole is None,
                     "a MAVLink task flies the nominal vehicle: no plant changes, noise or gains")

    @property
    def plant_dict(self) -> dict[str, float]:
        return dict(self.plant)

    @property
    def cost_s(self) -> float:
        """Rough cost (simulated seconds) for scheduling the longest tasks first."""
        if self.duration_s is not None:
            return float(self.duration_s)
        if self.scenario.startswith("{"):
            return float(json.loads(self.scenario).get("duration_s", 15.0))
        return 25.0 if self.scenario.startswith("paper") else 15.0


@dataclass(frozen=True)
class ReachingTask:
    """Reaching time of the sampled, lagged comparison system from s(0) = s0 (control-spec §5.6).

    s' = rho u_lag + d_sup sgn(s0): u is the law's switching command sampled every ts_s (zero-order
    hold) and passed through the first-order motor lag tau_s; rho, d_sup are the altitude
    channel's worst case for payload_g (controllers.bounds.altitude_uncertainty). law: "fxt" (all
    terms), "linear" (k1 phi + k4 s) or "finite" (k1 phi + k3 |s|^gamma); switching: "sgn"
    (reached = s crosses 0) or "sat" (reached = |s| <= eps).
    """

    task_id: str
    group: str
    law: str
    switching: str
    s0: float
    payload_g: float = 30.0
    ts_s: float = 0.005
    tau_s: float = 0.020
    t_max_s: float = 400.0
    tags: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        _require(self.law in ("fxt", "linear", "finite"), f"law must be fxt, linear or finite, got {self.law!r}")
        _require(self.switching in ("sgn", "sat"), f"switching must be sgn or sat, got {self.switching!r}")
        _require(_finite(self.s0) and self.s0 > 0, f"s0 must be a finite number > 0, got {self.s0!r}")
        for name in ("ts_s", "tau_s", "t_max_s"):
            _require(_finite(getattr(self, name)) and getattr(self, name) > 0, f"{name} must be > 0")

    @property
    def cost_s(self) -> float:
        # The finite-time-only law at large s0 is the slow one (about 3 s of CPU per 100 s).
        return 0.1 + (0.03 * math.sqrt(self.s0) if self.law == "finite" else 0.0)


@dataclass(frozen=True)
class FlightBatch:
    """In-process flight tasks run as one task (one pool or Dask task; the flights that share a
    control grid in one compiled call): their rows are those each task gives alone
    (gcs.campaign.tasks.run_batch; gcs.campaign.batch groups them)."""

    tasks: tuple[FlightTask, ...]

    def __post_init__(self) -> None:
        _require(len(self.tasks) > 0 and all(isinstance(t, FlightTask) and t.transport == "inprocess"
                                             for t in self.tasks), "a FlightBatch holds in-process FlightTasks")

    @property
    def task_id(self) -> str:
        return f"batch of {len(self.tasks)} from {self.tasks[0].task_id}"

    @property
    def cost_s(self) -> float:
        return sum(t.cost_s for t in self.tasks)


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    tasks: tuple
    monte_carlo: int = 0
    options: dict = field(default_factory=dict)


# ---- scenario variants -------------------------------------------------------------------------


def _sine_scenario(freq_hz: float, amplitude_m: float) -> str:
    name = f"sine-{freq_hz:g}hz"
    return json.dumps({
        "name": name,
        "description": f"Altitude sinusoid h = 1.0 + {amplitude_m:g} sin(2 pi {freq_hz:g} t) from hover at 1.0 m, 20 s; "
                       "metrics from 3 s.",
        "duration_s": 20.0, "start": "air", "payload_schedule": [[0.0, 0.0]], "metrics_from_s": 3.0,
        "references": {"x": 0.0, "y": 0.0, "h": {"initial": 1.0, "segments": [
            {"type": "sine", "t0": 0.0, "t1": 20.0, "amplitude": amplitude_m, "freq_hz": freq_hz}]}, "yaw": 0.0},
    }, sort_keys=True)


REACH_T_STEP_S = 3.0
REACH_H0_M = 2.0


def reach_step_scenario(step_m: float, payload_g: float = 30.0, after_s: float = 9.0) -> str:
    """Hover at 2 m with the payload from take-off, raw altitude step of ``step_m`` at 3 s: the
    full-plant fixed-time evidence (s0 = -kp * step right after the step)."""
    to = REACH_H0_M + step_m
    return json.dumps({
        "name": f"reach-step-{step_m:+g}m",
        "description": f"Hover at {REACH_H0_M:g} m with {payload_g:g} g, raw step to {to:g} m at {REACH_T_STEP_S:g} s.",
        "duration_s": REACH_T_STEP_S + after_s, "start": "air", "payload_schedule": [[0.0, payload_g]],
        "metrics_from_s": REACH_T_STEP_S,
        "references": {"x": 0.0, "y": 0.0, "h": {"initial": REACH_H0_M, "segments": [
            {"type": "step", "t": REACH_T_STEP_S, "to": to}]}, "yaw": 0.0},
        "step_events": [{"axis": "h", "t_s": REACH_T_STEP_S, "from": REACH_H0_M, "to": to}],
    }, sort_keys=True)


def _g(p: float) -> str:
    return f"{p:g}g"


# ---- the paper preset --------------------------------------------------------------------------


def _matrix(controllers, payloads, *, durations: dict | None = None, families=None, mavlink=False,
            setpoint="attitude") -> list[FlightTask]:
    durations = durations or {}
    transport = "mavlink" if mavlink else "inprocess"
    step_type = {
        "step": "step", "c2-step": "c2-step", "sine": "sine", "yaw-step": "yaw-step",
        "sine-0.5hz": _sine_scenario(0.5, 0.1),
    }
    families = families or ("paper", "step", "c2-step", "sine", "sine-0.5hz", "yaw-step", "payload-attach",
                            "payload-drop")
    tasks: list[FlightTask] = []
    for c in controllers:
        for p in payloads:
            for fam in families:
                common = dict(group="matrix", family=fam, controller=c, payload_g=p, transport=transport,
                              setpoint=setpoint, duration_s=durations.get(fam))
                if fam == "paper":
                    name = f"paper-{p:g}g" if p > 0 else "paper-10g"
                    tasks.append(FlightTask(task_id=f"matrix/paper/{c}/{_g(p)}", scenario=name,
                                            payload_schedule=((0.0, p),), keep_trace=True, **common))
                elif fam in ("payload-attach", "payload-drop"):
                    if p <= 0:
                        continue  # no event to measure
                    sched = ((0.0, 0.0), (5.0, p)) if fam == "payload-attach" else ((0.0, p), (5.0, 0.0))
                    tasks.append(FlightTask(task_id=f"matrix/{fam}/{c}/{_g(p)}", scenario=fam,
                                            payload_schedule=sched, keep_trace=(p == max(payloads)), **common))
                else:
                    tasks.append(FlightTask(task_id=f"matrix/{fam}/{c}/{_g(p)}", scenario=step_type[fam],
                                            payload_schedule=((0.0, p),), keep_trace=(fam == "step"), **common))
    return tasks


def _noisy(controllers, payloads, noise_scale=1.0, seed=0, duration_s=None) -> list[FlightTask]:
    return [FlightTask(task_id=f"noisy/sine/{c}/{_g(p)}", group="noisy", family="sine", scenario="sine",
                       controller=c, payload_g=p, payload_schedule=((0.0, p),), noise_scale=noise_scale,
                       seed=seed, duration_s=duration_s, tags=(("noise", noise_scale),))
            for c in controllers for p in payloads]


TUNING_FAMILIES = (("step", 0.0), ("step", 30.0), ("c2-step", 30.0), ("payload-attach", 30.0))
TUNING_POLES = (6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0)


def _tuning(poles=TUNING_POLES, families=TUNING_FAMILIES, duration_s=None, include_fxt=True) -> list[FlightTask]:
    """The PID tuning check: altitude PID with poles (l + p)^3 on the cost's scenarios, plus the
    FxT-sat law on the same scenarios (its cost on the same scale)."""
    tasks = []
    for fam, p in families:
        sched = ((0.0, 0.0), (5.0, 30.0)) if fam == "payload-attach" else ((0.0, p),)
        for pole in poles:
            tasks.append(FlightTask(task_id=f"tuning/{fam}/pid-p{pole:g}/{_g(p)}", group="tuning", family=fam,
                                    scenario=fam, controller="pid", payload_g=p, payload_schedule=sched,
                                    pid_pole=pole, duration_s=duration_s, tags=(("pid_pole", pole),)))
        if include_fxt:
            tasks.append(FlightTask(task_id=f"tuning/{fam}/fxt/{_g(p)}", group="tuning", family=fam, scenario=fam,
                                    controller="fxt", payload_g=p, payload_schedule=sched, duration_s=duration_s))
    # Not in the cost, shown beside it: what each candidate does with sensor noise (thrust TV).
    for pole in poles:
        tasks.append(FlightTask(task_id=f"tuning/noisy-sine/pid-p{pole:g}/30g", group="tuning", family="noisy-sine",
                                scenario="sine", controller="pid", payload_g=30.0, payload_schedule=((0.0, 30.0),),
                                noise_scale=1.0, pid_pole=pole, duration_s=duration_s, tags=(("pid_pole", pole),)))
    if include_fxt:
        tasks.append(FlightTask(task_id="tuning/noisy-sine/fxt/30g", group="tuning", family="noisy-sine",
                                scenario="sine", controller="fxt", payload_g=30.0, payload_schedule=((0.0, 30.0),),
                                noise_scale=1.0, duration_s=duration_s))
    return tasks


EVIDENCE_S0 = tuple(float(10.0 ** (k / 2.0)) for k in range(-6, 9))  # 1e-3 .. 1e4 m/s, half decades
# Raw steps of the full-plant evidence (m). Steps of 3 m or more trip the runner's divergence guard
# (|e_h| >= 3 m); -1.5 m with 30 g crashes every law (falling at zero thrust, then too little
# thrust to brake): kept, as saturated evidence that nothing is guaranteed outside the unsaturated set.
EVIDENCE_STEPS_M = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 2.0, 2.5, -0.003, -0.01, -0.03, -0.3, -1.0, -1.5)
EVIDENCE_PLANT_CONTROLLERS = ("fxt", "fxt-sgn", "pid-matched")


def _evidence(s0s=EVIDENCE_S0, steps=EVIDENCE_STEPS_M, plant_controllers=EVIDENCE_PLANT_CONTROLLERS,
              mavlink=False, after_s=9.0) -> list:
    tasks: list = []
    for sw in ("sgn", "sat"):
        for law in ("fxt", "linear", "finite"):
            for s0 in s0s:
                tasks.append(ReachingTask(task_id=f"evidence/comparison/{sw}/{law}/{s0:.3g}", group="evidence",
                                          law=law, switching=sw, s0=s0))
    for c in plant_controllers:
        for dh in steps:
            tasks.append(FlightTask(task_id=f"evidence/plant/{c}/{dh:+g}m", group="evidence", family="reach-step",
                                    scenario=reach_step_scenario(dh, after_s=after_s), controller=c, payload_g=30.0,
                                    transport="mavlink" if mavlink else "inprocess", tags=(("step_m", dh),)))
    return tasks


def paper_tasks(*, mavlink: bool = False, setpoint: str = "attitude", seed: int = 0) -> list:
    tasks = _matrix(PAPER_CONTROLLERS, PAYLOADS_G, mavlink=mavlink, setpoint=setpoint)
    if not mavlink:  # noise and gain changes need the in-process plant
        tasks += _noisy(PAPER_CONTROLLERS, (0.0, 30.0), seed=seed)
        tasks += _tuning()
    tasks += _evidence(mavlink=mavlink)
    return tasks


def smoke_tasks(*, mavlink: bool = False, setpoint: str = "attitude", seed: int = 0) -> list:
    """A reduced paper preset for tests: 2 controllers x 2 payloads, short runs, a few s0."""
    controllers, payloads = ("fxt", "pid"), (0.0, 30.0)
    durations = {"paper": 7.0, "step": 8.0, "payload-attach": 7.0}
    tasks = _matrix(controllers, payloads, durations=durations, families=("paper", "step", "payload-attach"),
                    mavlink=mavlink, setpoint=setpoint)
    if not mavlink:
        tasks += _noisy(("fxt",), (30.0,), seed=seed, duration_s=6.0)
        tasks += _tuning(poles=(8.0, 10.0), families=(("step", 0.0),), duration_s=8.0)
    tasks += _evidence(s0s=(0.01, 1.0, 100.0), steps=(0.1, 1.0), plant_controllers=("fxt",), mavlink=mavlink,
                       after_s=3.0)
    return tasks


# ---- robustness ----------------------------------------------------------------------------------

ROBUSTNESS_FAMILIES = (("step", 0.0), ("payload-attach", 30.0), ("yaw-step", 0.0))


def _robust_flight(group: str, point: str, c: str, fam: str, p: float, plant: dict, noise: float, seed: int,
                   tags: tuple) -> FlightTask:
    sched = ((0.0, 0.0), (5.0, p)) if fam == "payload-attach" else ((0.0, p),)
    plant_items = tuple((k, float(v)) for k, v in sorted(plant.items()) if k != "noise_scale")
    return FlightTask(task_id=f"{group}/{point}/{fam}/{c}", group=group, family=fam, scenario=fam, controller=c,
                      payload_g=p, payload_schedule=sched, seed=seed, noise_scale=noise, plant=plant_items,
                      tags=tags)


def robustness_tasks(*, seed: int = 0, controllers=PAPER_CONTROLLERS, families=ROBUSTNESS_FAMILIES,
                     sweeps: dict | None = None) -> list[FlightTask]:
    """One-at-a-time sweeps around the nominal plant; the nominal point is flown once."""
    sweeps = SWEEPS if sweeps is None else sweeps
    tasks: list[FlightTask] = []
    points: list[tuple[str, float | None]] = [("nominal", None)]
    for param, values in sweeps.items():
        points += [(param, v) for v in values if not math.isclose(v, NOMINAL_PLANT[param])]
    for param, value in points:
        plant = {} if value is None else {param: value}
        if param == "delay_samples":
            plant = {param: int(value)}
        noise = float(plant.get("noise_scale", 0.0))
        point = "nominal" if value is None else f"{param}={value:g}"
        tags = (("sweep_param", param), ("sweep_value", NOMINAL_PLANT.get(param) if value is None else value))
        for c in controllers:
            for fam, p in families:
                tasks.append(_robust_flight("sweep", point, c, fam, p, plant, noise, seed, tags))
    return tasks


def monte_carlo_tasks(n: int, *, seed: int = 0, controllers=PAPER_CONTROLLERS,
                      families=ROBUSTNESS_FAMILIES) -> list[FlightTask]:
    """``n`` joint samples of ROBUSTNESS_RANGES (uniform; delay uniform on {0..3}); sample i flies
    with noise seed ``seed * 100003 + i`` and the same plant for every controller."""
    if not (isinstance(n, int) and n > 0):
        raise ValueError(f"the Monte Carlo sample count must be an integer > 0, got {n!r}")
    rng = np.random.Generator(np.random.PCG64(seed))
    tasks: list[FlightTask] = []
    for i in range(n):
        draw = {}
        for key, (lo, hi) in ROBUSTNESS_RANGES.items():
            draw[key] = int(rng.integers(lo, hi + 1)) if key == "delay_samples" else float(rng.uniform(lo, hi))
        run_seed = seed * 100003 + i
        tags = (("mc_sample", i),) + tuple((f"mc_{k}", v) for k, v in draw.items())
        for c in controllers:
            for fam, p in families:
                tasks.append(_robust_flight("montecarlo", f"mc{i:04d}", c, fam, p, draw, draw["noise_scale"],
                                            run_seed, tags))
    return tasks


# ---- entry point ---------------------------------------------------------------------------------


def build_preset(name: str, *, monte_carlo: int | None = None, seed: int = 0, mavlink: bool = False,
                 setpoint: str = "attitude") -> Preset:
    """The task list of a preset (ValueError for an unknown name, a bad count or an impossible mix)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}")
    if monte_carlo is not None and not (isinstance(monte_carlo, int) and monte_carlo > 0):
        raise ValueError(f"--monte-carlo must be an integer > 0, got {monte_carlo!r}")
    if mavlink and (name == "robustness" or monte_carlo):
        raise ValueError("--mavlink flies the nominal emulator: it cannot run the robustness sweeps or the "
                         "Monte Carlo (plant changes); use it with --preset paper or smoke")
    if name == "paper":
        tasks = paper_tasks(mavlink=mavlink, setpoint=setpoint, seed=seed)
        desc = "Paper reproduction: 4 controllers x 4 payloads x scenarios, chattering, tuning check, fixed-time evidence."
    elif name == "smoke":
        tasks = smoke_tasks(mavlink=mavlink, setpoint=setpoint, seed=seed)
        desc = "Reduced paper preset (tests): 2 controllers x 2 payloads, short runs."
    else:
        tasks = robustness_tasks(seed=seed)
        desc = "Robustness: one-at-a-time sweeps of lag, delay, thrust limit, yaw inertia, torque coefficient, noise."
    if monte_carlo:
        tasks = tasks + monte_carlo_tasks(monte_carlo, seed=seed)
    if setpoint != "attitude":
        tasks = [_with_setpoint(t, setpoint) for t in tasks]
    ids = [t.task_id for t in tasks]
    if len(set(ids)) != len(ids):  # a preset bug, not a user error
        raise RuntimeError("duplicate task ids in preset " + name)
    return Preset(name=name, description=desc, tasks=tuple(tasks), monte_carlo=monte_carlo or 0,
                  options={"seed": seed, "mavlink": mavlink, "setpoint": setpoint})


def _with_setpoint(task, setpoint: str):
    if isinstance(task, FlightTask) and task.setpoint != setpoint:
        from dataclasses import replace
        return replace(task, setpoint=setpoint)
    return task
