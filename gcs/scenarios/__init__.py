"""Flight scenarios: references, payload schedule and metric events, loaded from JSON data.

Built-ins live in ``gcs/scenarios/builtin/*.json`` (package data, one file per scenario; DESIGN.md
"Scenarios"). Users add their own by passing a path: ``load_scenario("my.json")``. File format::

    {
      "name": "step",                      # optional for a user file (defaults to the file stem)
      "description": "...",
      "duration_s": 15,
      "start": "air",                      # "ground": resting on the ground; "air": hovering at h(0)
      "payload_schedule": [[0, 0], [5, 30]],   # (t_s, payload_g); payload before the first time is 0
      "metrics_from_s": 5,
      "references": {"x": 0, "y": 0, "h": <axis spec>, "yaw": <axis spec>},
      "step_events": [{"axis": "h", "t_s": 5, "from": 0.5, "to": 1.0, "until_s": null, "deg": false}],
      "payload_event_t_s": null,
      "formation": {"rotation": <axis spec>}  # optional: a fleet formation's heading about its centre
    }

Axis specs are those of ``controllers.references.from_spec``. Every loaded scenario's references must stay
inside a flight envelope (``controllers.envelope.FlightEnvelope``, the Mambo model's by default: altitude,
horizontal distance from the start, vertical and horizontal speed, tilt); a file is at most
``MAX_FILE_BYTES`` long and nested at most ``MAX_NESTING`` deep. ``step_event`` (one object) may be
given instead of ``step_events`` (a list, at most one per axis). A step event says where
settling time and overshoot are measured: from ``t_s`` to ``until_s`` (default: the end), with a
2 % band of |to - from|; "deg": true gives yaw values in degrees. ``payload_event_t_s`` is where
sag and recovery are measured from.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from controllers.envelope import FlightEnvelope, check_trajectory
from controllers.references import AxisTrajectory, ReferenceTrajectory, from_spec as axis_from_spec

__all__ = [
    "MAX_FILE_BYTES", "MAX_NESTING", "Scenario", "ScenarioError", "StepEvent", "builtin_names", "load_scenario", "parse_payload_schedule",
    "scenario_from_dict",
]


class ScenarioError(ValueError):
    """A scenario that cannot be loaded or is invalid (a ValueError: bad usage, exit status 2)."""


MAX_FILE_BYTES = 1 << 20  # a scenario is a page of JSON; anything bigger is not one
MAX_NESTING = 32  # the deepest real file nests 6 levels (references.h.segments[i].points[j])
# The climb an "air" start is flown from (gcs.flight.segments.TAKEOFF_S, a test keeps them equal): a C^2
# quintic from the ground to h(0), whose peak vertical speed 1.875 h(0) / AIR_START_CLIMB_S must fit too.
AIR_START_CLIMB_S = 3.0


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class StepEvent:
    """A reference step whose settling time and overshoot are reported.

    axis: "h" (m) or "yaw" (rad). Measured over [t_s, until_s] (until_s None: to the end of the
    run), 2 % band of |to_value - from_value|.
    """

    axis: str
    t_s: float
    from_value: float
    to_value: float
    until_s: float | None = None

    def __post_init__(self) -> None:
        if self.axis not in ("h", "yaw"):
            raise ScenarioError(f"step event axis must be 'h' or 'yaw', got {self.axis!r}")
        if not (_num(self.t_s) and self.t_s >= 0):
            raise ScenarioError(f"step event t_s must be a finite time >= 0, got {self.t_s!r}")
        for name in ("from_value", "to_value"):
            if not _num(getattr(self, name)):
                raise ScenarioError(f"step event {name} must be a finite number, got {getattr(self, name)!r}")
        if self.from_value == self.to_value:
            raise ScenarioError("step event from and to must differ (the step size is the 2 % band's base)")
        if self.until_s is not None and not (_num(self.until_s) and self.until_s > self.t_s):
            raise ScenarioError(f"step event until_s must be > t_s ({self.t_s!r}), got {self.until_s!r}")


def _validate_schedule(schedule: Any) -> tuple[tuple[float, float], ...]:
    try:
        items = [tuple(p) for p in schedule]
    except TypeError:
        raise ScenarioError(f"payload schedule must be a list of (t_s, payload_g) pairs, got {schedule!r}") from None
    out: list[tuple[float, float]] = []
    for i, p in enumerate(items):
        if len(p) != 2:
            raise ScenarioError(f"payload schedule entry {i} must be a (t_s, payload_g) pair, got {p!r}")
        t, g = p
        if not (_num(t) and t >= 0):
            raise ScenarioError(f"payload schedule entry {i}: time must be a finite number >= 0 s, got {t!r}")
        if not (_num(g) and g >= 0):
            raise ScenarioError(f"payload schedule entry {i}: payload must be a finite number >= 0 g, got {g!r}")
        if out and not t > out[-1][0]:
            raise ScenarioError(
                f"payload schedule times must increase: entry {i} at {t!r} s after {out[-1][0]!r} s"
            )
        out.append((float(t), float(g)))
    if not out:
        raise ScenarioError("payload schedule is empty (use [[0, 0]] for no payload)")
    return tuple(out)


def parse_payload_schedule(text: str) -> tuple[tuple[float, float], ...]:
    """Parse ``"T:G,T:G,..."`` (s, g) into ((t_s, payload_g), ...). A bare ``"G"`` means ``"0:G"``.

    Examples: ``"0:30"`` (30 g from take-off), ``"0:0,5:30"`` (attach 30 g at 5 s), ``"20"``.
    Raises ScenarioError on bad syntax, negative or non-finite values, or unsorted times.
    """
    if not isinstance(text, str) or not text.strip():
        raise ScenarioError(f"payload schedule: expected 'T:G,T:G,...' (s:g), got {text!r}")
    parts = [p.strip() for p in text.split(",")]
    pairs: list[tuple[float, float]] = []
    for i, part in enumerate(parts):
        fields = part.split(":")
        if len(parts) == 1 and len(fields) == 1:
            fields = ["0", fields[0]]
        if len(fields) != 2 or not all(f.strip() for f in fields):
            raise ScenarioError(f"payload schedule: bad entry {part!r} (expected T:G, e.g. 5:30)")
        try:
            t, g = float(fields[0]), float(fields[1])
        except ValueError:
            raise ScenarioError(f"payload schedule: bad number in {part!r} (expected T:G, e.g. 5:30)") from None
        if not (math.isfinite(t) and math.isfinite(g)):
            raise ScenarioError(f"payload schedule: non-finite value in {part!r}")
        if t < 0 or g < 0:
            raise ScenarioError(f"payload schedule: negative value in {part!r} (time and payload must be >= 0)")
        pairs.append((t, g))
    return _validate_schedule(pairs)


@dataclass(frozen=True)
class Scenario:
    """A flight scenario (times in s, payload in g, references in SI/rad, h up).

    start: "ground" (vehicle resting on the ground) or "air" (airborne in hover at h(0) of the
    references). payload_schedule: ((t_s, payload_g), ...), times increasing; the value at t = 0
    is the take-off payload, 0 before the first entry. Metrics (gcs.flight_metrics) are taken over
    t >= metrics_from_s; settling/overshoot on ``step_events``; sag/recovery from
    ``payload_event_t_s`` (None: not reported). Use ``dataclasses.replace`` to derive a variant
    (e.g. another payload schedule); it is validated again.
    """

    name: str
    description: str
    duration_s: float
    start: str
    payload_schedule: tuple[tuple[float, float], ...]
    metrics_from_s: float
    references: ReferenceTrajectory
    step_events: tuple[StepEvent, ...] = ()
    payload_event_t_s: float | None = None
    source: str = field(default="", compare=False)
    # A fleet flight's formation heading about its centre (the x/y references), rad; None: fixed.
    formation_rotation: AxisTrajectory | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ScenarioError(f"scenario name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise ScenarioError(f"{self.name}: description must be a string")
        if not (_num(self.duration_s) and self.duration_s > 0):
            raise ScenarioError(f"{self.name}: duration_s must be a finite number > 0, got {self.duration_s!r}")
        if self.start not in ("ground", "air"):
            raise ScenarioError(f"{self.name}: start must be 'ground' or 'air', got {self.start!r}")
        object.__setattr__(self, "payload_schedule", _validate_schedule(self.payload_schedule))
        if not (_num(self.metrics_from_s) and 0 <= self.metrics_from_s < self.duration_s):
            raise ScenarioError(
                f"{self.name}: metrics_from_s must be in [0, duration_s={self.duration_s}), got {self.metrics_from_s!r}"
            )
        if not isinstance(self.references, ReferenceTrajectory):
            raise ScenarioError(f"{self.name}: references must be a ReferenceTrajectory")
        if self.start == "air" and not self.references.h.sample(0.0).pos > 0:
            raise ScenarioError(f"{self.name}: start 'air' needs an initial altitude reference h(0) > 0 m")
        events = tuple(self.step_events)
        if not all(isinstance(e, StepEvent) for e in events):
            raise ScenarioError(f"{self.name}: step_events must hold StepEvent objects")
        axes = [e.axis for e in events]
        if len(set(axes)) != len(axes):
            raise ScenarioError(f"{self.name}: at most one step event per axis, got {axes}")
        for e in events:
            if e.t_s >= self.duration_s:
                raise ScenarioError(f"{self.name}: step event on {e.axis} at {e.t_s} s is not before the end")
        object.__setattr__(self, "step_events", events)
        if self.formation_rotation is not None and not isinstance(self.formation_rotation, AxisTrajectory):
            raise ScenarioError(f"{self.name}: formation_rotation must be an AxisTrajectory or None")
        p = self.payload_event_t_s
        if p is not None and not (_num(p) and 0 <= p < self.duration_s):
            raise ScenarioError(f"{self.name}: payload_event_t_s must be in [0, duration_s), got {p!r}")

    def payload_g_at(self, t_s: float) -> float:
        """Payload on board at ``t_s`` (g): the last schedule entry at or before t, else 0."""
        g = 0.0
        for t, v in self.payload_schedule:
            if t <= t_s:
                g = v
            else:
                break
        return g

    @property
    def takeoff_payload_g(self) -> float:
        return self.payload_g_at(0.0)

    @property
    def initial_altitude_m(self) -> float:
        """h(0) of the reference: where an "air" start hovers."""
        return self.references.h.sample(0.0).pos

    def step_event(self, axis: str) -> StepEvent | None:
        """The step event on ``axis`` ("h" or "yaw"), or None."""
        for e in self.step_events:
            if e.axis == axis:
                return e
        return None


_KEYS_REQUIRED = ("duration_s", "start", "references")
_KEYS_OPTIONAL = (
    "name", "description", "payload_schedule", "metrics_from_s", "step_events", "step_event", "payload_event_t_s",
    "formation",
)
_EVENT_KEYS = {"axis", "t_s", "from", "to", "until_s", "deg"}


def _event_from_dict(d: Any, where: str) -> StepEvent:
    if not isinstance(d, dict):
        raise ScenarioError(f"{where}: must be an object with axis, t_s, from, to")
    unknown = sorted(set(d) - _EVENT_KEYS)
    if unknown:
        raise ScenarioError(f"{where}.{unknown[0]}: unknown key (allowed: {', '.join(sorted(_EVENT_KEYS))})")
    missing = [k for k in ("axis", "t_s", "from", "to") if k not in d]
    if missing:
        raise ScenarioError(f"{where}.{missing[0]}: missing")
    deg = d.get("deg", False)
    if not isinstance(deg, bool):
        raise ScenarioError(f"{where}.deg: must be true or false")
    for k in ("from", "to"):
        if not _num(d[k]):
            raise ScenarioError(f"{where}.{k}: must be a finite number, got {d[k]!r}")
    scale = math.pi / 180.0 if deg else 1.0
    try:
        return StepEvent(d["axis"], d["t_s"], d["from"] * scale, d["to"] * scale, d.get("until_s"))
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def scenario_from_dict(d: Any, source: str = "<dict>", default_name: str | None = None,
                       envelope: FlightEnvelope | None = None) -> Scenario:
    """Build and validate a Scenario from plain data (the JSON format in the module docstring), its
    references inside ``envelope`` (default: ``FlightEnvelope.mambo()``) over the whole duration.
    Errors are ScenarioError messages prefixed by ``source``."""
    if not isinstance(d, dict):
        raise ScenarioError(f"{source}: a scenario must be a JSON object")
    unknown = sorted(set(d) - set(_KEYS_REQUIRED) - set(_KEYS_OPTIONAL))
    if unknown:
        raise ScenarioError(
            f"{source}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(_KEYS_REQUIRED + _KEYS_OPTIONAL))})"
        )
    missing = [k for k in _KEYS_REQUIRED if k not in d]
    if missing:
        raise ScenarioError(f"{source}: missing key {missing[0]!r}")
    name = d.get("name", default_name)
    if name is None:
        raise ScenarioError(f"{source}: missing key 'name'")
    if "step_event" in d and "step_events" in d:
        raise ScenarioError(f"{source}: give 'step_event' or 'step_events', not both")
    try:
        refs = ReferenceTrajectory.from_spec(d["references"], where="references")
        if "step_event" in d:
            raw_events = [] if d["step_event"] is None else [d["step_event"]]
            events = tuple(_event_from_dict(e, "step_event") for e in raw_events)
        else:
            raw = d.get("step_events", [])
            if not isinstance(raw, list):
                raise ScenarioError("step_events: must be a list")
            events = tuple(_event_from_dict(e, f"step_events[{i}]") for i, e in enumerate(raw))
        scenario = Scenario(
            name=name,
            description=d.get("description", ""),
            duration_s=d["duration_s"],
            start=d["start"],
            payload_schedule=d.get("payload_schedule", [[0, 0]]),
            metrics_from_s=d.get("metrics_from_s", 0.0),
            references=refs,
            step_events=events,
            payload_event_t_s=d.get("payload_event_t_s"),
            source=source,
            formation_rotation=_formation_from_dict(d.get("formation")),
        )
        envelope = envelope or FlightEnvelope.mambo()
        check_trajectory(scenario.references, scenario.duration_s, envelope)
        climb_m_s = 1.875 * scenario.initial_altitude_m / AIR_START_CLIMB_S
        if scenario.start == "air" and climb_m_s > envelope.vz_max_m_s:
            raise ScenarioError(f"references.h: start 'air' at h(0) = {scenario.initial_altitude_m:g} m needs a "
                                f"{AIR_START_CLIMB_S:g} s climb at up to {climb_m_s:g} m/s > vz_max_m_s = "
                                f"{envelope.vz_max_m_s:g} m/s (flight envelope)")
        return scenario
    except ValueError as exc:  # ScenarioError and the references' ValueError
        raise ScenarioError(f"{source}: {exc}") from None


def _formation_from_dict(d: Any) -> AxisTrajectory | None:
    """``"formation": {"rotation": <axis spec>}``: the formation's heading about its centre (a fleet
    flight, ``fxt fly --vehicles N``; a single vehicle sits at the centre). None when absent."""
    if d is None:
        return None
    if not isinstance(d, dict) or set(d) - {"rotation"}:
        raise ScenarioError("formation: must be an object with 'rotation' (an axis spec, e.g. deg: true)")
    return axis_from_spec(d.get("rotation", 0.0), where="formation.rotation")


def _builtin_dir():
    return resources.files("gcs.scenarios").joinpath("builtin")


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    return sorted(p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".json"))


_JSON_SPECIAL = re.compile(r'["\\\[\]{}]')


def _nesting(text: str, stop_above: int = MAX_NESTING) -> int:
    """The deepest nesting of arrays/objects in JSON ``text`` (brackets inside strings ignored), or the
    first depth above ``stop_above``; one linear pass, whatever the text (no backtracking regex)."""
    depth = deepest = 0
    in_string = False
    skip = -1  # the character after a backslash inside a string
    for m in _JSON_SPECIAL.finditer(text):
        i, c = m.start(), m.group()
        if i == skip:
            continue
        if in_string:
            if c == "\\":
                skip = i + 1
            elif c == '"':
                in_string = False
        elif c == '"':
            in_string = True
        elif c in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > stop_above:
                    break
        elif c in "]}":
            depth -= 1
    return deepest


def _load_json(text: str, source: str) -> Any:
    # checked before parsing: the parser (and the spec readers after it) recurse once per level
    if _nesting(text) > MAX_NESTING:
        raise ScenarioError(f"{source}: nested deeper than {MAX_NESTING} levels (not a scenario file)")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{source}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: nested too deeply (not a scenario file)") from None


def load_scenario(name_or_path: str | Path, envelope: FlightEnvelope | None = None) -> Scenario:
    """A built-in scenario by name (see ``builtin_names()``) or a user scenario from a .json path,
    its references inside ``envelope`` (default: ``FlightEnvelope.mambo()``).

    Raises ScenarioError (a ValueError) for an unknown name (the message lists the available
    ones), a missing, unreadable or oversized file, invalid or too deeply nested JSON, an invalid
    scenario or one that leaves the envelope.
    """
    s = str(name_or_path)
    looks_like_path = isinstance(name_or_path, Path) or s.endswith(".json") or "/" in s or "\\" in s
    if looks_like_path:
        path = Path(s).expanduser()
        if not path.is_file():
            raise ScenarioError(f"scenario file not found: {s}")
        try:
            with path.open("rb") as f:
                data = f.read(MAX_FILE_BYTES + 1)
            if len(data) > MAX_FILE_BYTES:
                raise ScenarioError(f"{s}: larger than {MAX_FILE_BYTES} bytes (not a scenario file)")
            text = data.decode("utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"cannot read scenario file {s}: {exc}") from None
        return scenario_from_dict(_load_json(text, s), source=s, default_name=path.stem, envelope=envelope)
    names = builtin_names()
    if s not in names:
        raise ScenarioError(f"unknown scenario {s!r}; available: {', '.join(names)} (or a path to a .json file)")
    text = _builtin_dir().joinpath(f"{s}.json").read_text(encoding="utf-8")
    src = f"built-in scenario {s}"
    return scenario_from_dict(_load_json(text, src), source=src, default_name=s, envelope=envelope)
