"""How the app left the vehicle when it stopped, said loudly when it is still armed:
:class:`VehicleLeft` and its ``VEHICLE STILL ARMED`` message (``fxt fly``'s exit status 3)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from link.session import VehicleSession


@dataclass(frozen=True)
class VehicleLeft:
    """The vehicle as last known when the app stopped: ``armed`` (last reported; with the link lost
    its true state is unknown and taken as armed if it was), altitude ``h_m`` (m, up-positive, the
    last valid LOCAL_POSITION_NED), ``mode``, ``link_up``, ``last_seen_s`` (s since its last
    HEARTBEAT; inf if never) and ``params_left`` (the flight parameters still changed, as text)."""

    armed: bool
    h_m: float
    mode: str
    link_up: bool
    last_seen_s: float
    params_left: str = ""

    @classmethod
    def of(cls, session: VehicleSession, params_left: str = "", now: float | None = None) -> "VehicleLeft":
        st = session.state
        now = time.monotonic() if now is None else now
        return cls(armed=bool(st.armed), h_m=st.h, mode=st.mode_name, link_up=bool(st.connected),
                   last_seen_s=st.heartbeat_age_s(now), params_left=params_left)

    def message(self) -> str:
        """The loud report (several lines) for stderr; "" when the vehicle is disarmed."""
        if not self.armed:
            return ""
        seen = "never" if math.isinf(self.last_seen_s) else f"{self.last_seen_s:.1f} s ago"
        lines = [f"VEHICLE STILL ARMED: h={self.h_m:.2f} m, mode {self.mode}, "
                 f"link {'up' if self.link_up else 'lost'}, last seen {seen}"]
        if self.params_left:
            lines.append(f"flight parameters still changed (not restored while armed): {self.params_left}")
        return "\n".join(lines)
