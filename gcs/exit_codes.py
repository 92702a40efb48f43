"""Exit status of every ``fxt`` command (DESIGN.md: 0 success, 1 failed flight, 2 bad usage)."""

OK = 0  # success
FAILED = 1  # a failed flight (crash, divergence, vehicle lost) or a runtime failure (port in use)
USAGE = 2  # bad usage: argparse's convention, also for values it cannot check (an unknown scenario)
DEGRADED = 4  # fxt fly: the flight completed but missed its quality limits (outcome "degraded"; --accept-degraded: 0)
INTERRUPTED = 130  # Ctrl-C / SIGTERM (128 + SIGINT)
