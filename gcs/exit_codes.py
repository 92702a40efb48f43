"""Exit status of every ``fxt`` command (DESIGN.md: 0 success, 1 failed flight, 2 bad usage)."""

OK = 0  # success
FAILED = 1  # a failed flight (crash, divergence, vehicle lost) or a runtime failure (port in use)
USAGE = 2  # bad usage: argparse's convention, also for values it cannot check (an unknown scenario)
INTERRUPTED = 130  # Ctrl-C / SIGTERM (128 + SIGINT)
