"""What the dashboard shows of the laws flown: their gains and boundary-layer widths."""

from __future__ import annotations

import dataclasses
import enum
import math

from controllers.cascade import Cascade, ControllerKind, make_laws


_NAN = math.nan


def gains_table(kind: ControllerKind, cascade: Cascade) -> tuple:
    """((channel, ((name, value), ...)), ...) of the altitude and yaw laws flown by ``kind``."""
    out = []
    for channel, law in zip(("altitude", "yaw"), make_laws(kind, cascade.gains)):
        g = law.gains
        pairs = []
        for f in dataclasses.fields(g):
            v = getattr(g, f.name)
            if isinstance(v, enum.Enum):
                v = v.value
            if isinstance(v, float) and math.isinf(v):
                continue  # unbounded limits say nothing
            if f.name == "derivative_filter_hz" and v is None:
                continue
            pairs.append((f.name, v))
        out.append((channel, tuple(pairs)))
    return tuple(out)


def boundary_layers(kind: ControllerKind, cascade: Cascade) -> tuple[float, float]:
    """Boundary-layer widths (eps) of the laws of ``kind``; NaN where there is none."""
    out = []
    for law in (cascade.altitude, cascade.yaw):
        g = law.gains
        sw = getattr(g, "switching", None)
        eps = getattr(g, "epsilon", None)
        if eps is None or getattr(sw, "value", sw) == "sgn" or (getattr(g, "k1", 0.0) == 0.0):
            out.append(_NAN)
        else:
            out.append(float(eps))
    return out[0], out[1]
