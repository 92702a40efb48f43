"""Exit status of every ``fxt`` command (DESIGN.md: 0 success, 1 failed flight, 2 bad usage; 3 vehicle
left armed)."""

OK = 0  # success
FAILED = 1  # a failed flight (crash, divergence, vehicle lost) or a runtime failure (port in use)
USAGE = 2  # bad usage: argparse's convention, also for values it cannot check (an unknown scenario)
VEHICLE_ARMED = 3  # fxt fly ended with the vehicle still armed (or its state unknown: link lost), said loudly
DEGRADED = 4  # fxt fly: the flight completed but missed its quality limits (outcome "degraded"; --accept-degraded: 0)
INTERRUPTED = 130  # Ctrl-C / SIGTERM (128 + SIGINT)
