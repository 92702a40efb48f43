"""``python -m sim_vehicle``: the MAVLink vehicle emulator (same flags as ``fxt sim``)."""

import argparse
import sys

from sim_vehicle.cli import add_sim_arguments, run_sim


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sim_vehicle",
        description="Serve the emulated Parrot-Mambo-sized quadrotor over MAVLink 2 (PX4-like).")
    add_sim_arguments(parser)
    return run_sim(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
