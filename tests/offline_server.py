"""A SimServer with no sockets, for tests that drive its ticks and commands by hand: each link's
endpoint is a :class:`Capture` that keeps what the server sends (shared by the stream, sensor and
link tests)."""

from __future__ import annotations

from sim_vehicle.mavlink_server import SimServer, SimServerConfig, _Link


class Capture:
    """An endpoint that records the messages sent to it."""

    stats = None

    def __init__(self) -> None:
        self.sent: list = []

    def send(self, msg) -> bool:
        self.sent.append(msg)
        return True


class FakeMsg:
    """The source of a command handed to ``SimServer._command`` (a GCS at 255/230)."""

    def get_srcSystem(self) -> int:
        return 255

    def get_srcComponent(self) -> int:
        return 230


def offline_server(*, per_link_rates: bool = False, record_events: bool = False, **cfg) -> SimServer:
    """A server with two capturing links ("mavlink", "gcs"). ``per_link_rates``: each link starts
    at its own default stream rates (else both at the offboard link's); ``record_events``: the
    server's events are kept in ``server.events``."""
    cfg.setdefault("mavlink_url", "udpin:127.0.0.1:0")
    server = SimServer(SimServerConfig(**cfg))
    links = []
    for name in ("mavlink", "gcs"):
        lk = _Link.__new__(_Link)
        lk.name, lk.ep, lk.every, lk.param_queue, lk.n_peers, lk.listening = (
            name, Capture(), server._default_every(name) if per_link_rates else server._default_every(), [], 0, False)
        lk.px4 = server._px4_schedules(name)
        links.append(lk)
    server.links = links
    if record_events:
        server.events = []  # type: ignore[attr-defined]
        server.on_event = server.events.append
    return server
