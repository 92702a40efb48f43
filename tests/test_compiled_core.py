"""The compiled core (issue 14): one implementation of each kernel, and every form of it agrees.

* compiled (numba) and interpreted (the same source, ``.py_func``) kernels give the same numbers;
* the batch form (N vehicles as rows of arrays) gives, row by row, what the scalar form gives;
* a read-only install with no writable cache directory still imports and runs.

Tolerance: 1e-9 relative (the forms are in fact bit-identical: no fast-math, the same libm).
"""

import math
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from controllers import jit
from sim_vehicle import physics as P
from sim_vehicle.params import VehicleParams

REL = 1e-9


def _close(a, b, rel=REL, abs_=1e-300):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.all(np.abs(a - b) <= rel * np.maximum(np.abs(a), np.abs(b)) + abs_)


def _random_bodies(n, seed=1):
    rng = np.random.default_rng(seed)
    base = VehicleParams.mambo()
    bodies = []
    for i in range(n):
        from dataclasses import replace
        prm = replace(base, motor_tau_s=float(rng.uniform(0.01, 0.04)),
                      angular_drag_nm_per_rad_s=float(rng.choice([0.0, 1e-4])))
        b = P.RigidBody(prm, payload_kg=float(rng.uniform(0.0, 0.03)), payload_yaw_effects=bool(i % 2))
        b.wind_n, b.wind_e, b.wind_d = rng.normal(0.0, 1.0, 3)
        hover = b.mass_kg * prm.gravity_m_s2 / 4.0
        b.reset(z_m=float(-rng.uniform(0.0, 2.0)) if i % 5 else 0.0, yaw_rad=float(rng.uniform(-3, 3)),
                roll_rad=float(rng.normal(0, 0.2)), pitch_rad=float(rng.normal(0, 0.2)),
                vx_m_s=float(rng.normal(0, 1)), vz_m_s=float(rng.normal(0, 1)), rotor_thrusts_n=(hover,) * 4)
        b.set_body_rates(*rng.normal(0.0, 1.0, 3))
        bodies.append(b)
    return bodies, rng


def _commands(rng, bodies, steps):
    hover = np.array([b.mass_kg * b.params.gravity_m_s2 / 4.0 for b in bodies])
    cmd = hover[None, :, None] * (1.0 + 0.3 * rng.standard_normal((steps, len(bodies), 4)))
    cmd[steps // 3, 0, 0] = np.nan  # NaN is a stopped rotor
    cmd[steps // 2, 1, :] = 10.0  # clamped to the rotor maximum
    return cmd


def test_physics_kernel_compiled_equals_interpreted():
    if not jit.COMPILED:
        pytest.skip("numba not compiling here")
    bodies, rng = _random_bodies(6)
    cmd = _commands(rng, bodies, 400)
    for i, b in enumerate(bodies):
        s_c, k = b.state_array.copy(), b.constants_array.copy()
        P.set_step_constants(k, 0.001, b.params.motor_tau_s)
        s_i = s_c.copy()
        for j in range(cmd.shape[0]):
            P.rigid_body_step(s_c, k, 0.001, *cmd[j, i])
            P.rigid_body_step.py_func(s_i, k, 0.001, *cmd[j, i])
        assert _close(s_c, s_i), (i, s_c - s_i)


def test_physics_batch_equals_scalar_row_by_row():
    bodies, rng = _random_bodies(24, seed=2)
    steps = 1500  # 1.5 s: lift-offs, touchdowns and crashes happen in the sample
    cmd = _commands(rng, bodies, steps)
    S = np.stack([b.state_array for b in bodies]).copy()
    K = np.stack([b.constants_array for b in bodies]).copy()
    for i, b in enumerate(bodies):
        P.set_step_constants(K[i], 0.001, b.params.motor_tau_s)
    for j in range(steps):
        P.rigid_body_step_batch(S, K, 0.001, np.ascontiguousarray(cmd[j]))
        for i, b in enumerate(bodies):
            b.step(0.001, tuple(cmd[j, i]))
    for i, b in enumerate(bodies):
        assert _close(S[i], b.state_array), (i, S[i] - b.state_array)
    assert any(b.on_ground for b in bodies) and any(not b.on_ground for b in bodies)


def test_advance_equals_repeated_steps():
    bodies, rng = _random_bodies(2, seed=3)
    a, b = bodies[1], P.RigidBody(bodies[1].params, payload_kg=bodies[1].payload_kg)
    b.state_array[:] = a.state_array
    b.constants_array[:] = a.constants_array
    cmd = (0.2, 0.19, 0.21, 0.2)
    a.advance(0.001, 50, cmd)
    for _ in range(50):
        b.step(0.001, cmd)
    assert _close(a.state_array, b.state_array)


def test_state_reads_are_python_floats():
    b = P.RigidBody(payload_kg=0.01)
    b.reset(z_m=-1.0, rotor_thrusts_n=(0.2,) * 4)
    b.step(0.001, (0.2, 0.2, 0.2, 0.2))
    for v in (*b.position_ned_m, *b.velocity_ned_m_s, *b.quaternion, *b.euler_rad, b.t_s, b.thrust_n,
              *b.rotor_thrusts_n, *b.accel_ned_m_s2, b.wind_n):
        assert type(v) is float
    assert b.on_ground is False and b.crashed is False


def test_read_only_install_without_a_writable_cache_still_runs(tmp_path):
    """A site-packages the user cannot write, a HOME without a cache: the kernels still compile
    (into the temporary directory, or uncached) and give the same step."""
    if not jit.COMPILED:
        pytest.skip("numba not compiling here")
    root = pathlib.Path(__file__).resolve().parents[1]
    site = tmp_path / "site"
    for pkg in ("controllers", "sim_vehicle", "link"):
        shutil.copytree(root / pkg, site / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    # every __pycache__ a file, so neither numba nor Python can write there, even as root
    for d in [site, *(p for p in site.rglob("*") if p.is_dir())]:
        (d / "__pycache__").write_text("not a directory")
    home = tmp_path / "home"
    home.write_text("not a directory either")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(PYTHONPATH=str(site), HOME=str(home), TMPDIR=str(tmp), PYTHONDONTWRITEBYTECODE="1")
    code = ("import sim_vehicle.physics as P; b = P.RigidBody(); b.reset(z_m=-1.0, rotor_thrusts_n=(0.2,)*4); "
            "b.step(0.001, (0.3, 0.3, 0.3, 0.3)); print(repr(b.position_ned_m[2]), P.__file__)")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=str(tmp), capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    z, path = out.stdout.split()
    assert path.startswith(str(site))
    ref = P.RigidBody()
    ref.reset(z_m=-1.0, rotor_thrusts_n=(0.2,) * 4)
    ref.step(0.001, (0.3, 0.3, 0.3, 0.3))
    assert float(z) == ref.position_ned_m[2]


# ---- the controllers' kernels: compiled == interpreted ------------------------------------------

def _interpreted(monkeypatch):
    """Swap every compiled kernel the controllers and the vehicle call for its interpreted source
    (module globals are what the Python wrappers and, interpreted, the kernels themselves look up)."""
    import controllers.attitude as A
    import controllers.cascade as C
    import controllers.fixed_time as F
    import controllers.laws as Lw
    import controllers.outer_loop as O
    import controllers.pid as Pd
    import sim_vehicle.mixer as Mx
    import sim_vehicle.vehicle as V
    import sim_vehicle.yaw_tracking as Y

    names = {
        Lw: ["law_update", "fxt_switching"], F: ["_law_update"], Pd: ["_law_update"], A: ["attitude_update", "law_update"],
        O: ["tilt_kernel"], C: ["cascade_step", "law_update", "attitude_update", "tilt_kernel"],
        Mx: ["mixer_mix"], Y: ["body_rate_yaw"],
        V: ["vehicle_advance", "attitude_update", "mixer_mix", "body_rate_yaw", "rigid_body_step",
            "quaternion_euler"],
        P: ["rigid_body_step", "quaternion_euler", "truth_vector"],
    }
    for mod, ns in names.items():
        for n in ns:
            f = getattr(mod, n)
            monkeypatch.setattr(mod, n, getattr(f, "py_func", f))


def _fly(kind, mode, steps=1200, *, compiled_vehicle=True, payload=0.02):
    """A short closed loop (take-off, a yaw and altitude step) -> the log of setpoints and states."""
    from controllers.cascade import Cascade
    from controllers.types import AxisRef, Reference
    from gcs.simulate import apply_setpoint
    from sim_vehicle.vehicle import SimVehicle

    cascade = Cascade(kind=kind, mode=mode)
    v = SimVehicle(payload_kg=payload)
    v.compiled_step = compiled_vehicle
    v.armed = True
    rows = []
    for k in range(steps):
        t = k * 0.005
        ref = Reference(h=AxisRef(min(1.0, 0.5 * t), 0.5 if t < 2 else 0.0, 0.0),
                        yaw=AxisRef(0.4 if t > 3 else 0.0, 0.0, 0.0), x=AxisRef(0.1 if t > 4 else 0.0, 0.0, 0.0))
        st = v.truth()
        sp = cascade.step(st, ref, 0.005)
        apply_setpoint(v, sp)
        v.step(0.005)
        rows.append([sp.thrust_n, sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s, sp.torque_yaw_nm, sp.s_h, sp.s_yaw,
                     st.z_m, st.yaw_rad, st.x_m, *v.rotor_commands_n])
    return np.array(rows)


@pytest.mark.parametrize("kind", ["fxt", "fxt-sgn", "pid", "pid-matched"])
@pytest.mark.parametrize("mode", ["attitude", "torque"])
def test_cascade_and_vehicle_compiled_equal_interpreted(kind, mode, monkeypatch):
    if not jit.COMPILED:
        pytest.skip("numba not compiling here")
    compiled = _fly(kind, mode, 600)
    _interpreted(monkeypatch)
    interpreted = _fly(kind, mode, 600)
    assert _close(compiled, interpreted)


@pytest.mark.parametrize("mode", ["attitude", "torque"])
def test_vehicle_compiled_period_equals_the_interpreted_loop(mode):
    """SimVehicle.step's compiled period (vehicle_advance) and its interpreted per-step loop
    (_onboard + RigidBody.step) give the same flight."""
    a = _fly("fxt", mode, compiled_vehicle=True)
    b = _fly("fxt", mode, compiled_vehicle=False)
    assert _close(a, b)


def test_the_cache_is_keyed_on_every_kernel_source(tmp_path):
    """numba checks only a cached function's own file: editing laws.py must still recompile the
    cascade kernel that calls law_update, so fxt's cache directory is named after all of them."""
    root = pathlib.Path(__file__).resolve().parents[1]
    tree = tmp_path / "tree"
    for pkg in ("controllers", "sim_vehicle"):
        shutil.copytree(root / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    code = "from controllers.jit import source_fingerprint; print(source_fingerprint())"
    env = dict(os.environ, PYTHONPATH=str(tree))

    def fingerprint():
        return subprocess.run([sys.executable, "-c", code], env=env, cwd=str(tmp_path), capture_output=True,
                              text=True, check=True).stdout.strip()

    before = fingerprint()
    laws = tree / "controllers" / "laws.py"
    laws.write_text(laws.read_text() + "\n# edited\n")
    assert fingerprint() != before
    if jit.COMPILED and not os.environ.get("NUMBA_CACHE_DIR"):
        from numba.core import config

        assert config.CACHE_DIR.endswith(jit.source_fingerprint())
