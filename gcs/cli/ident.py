"""``fxt ident``: fly the identification script against a MAVLink autopilot and record it (gcs/ident)."""

from __future__ import annotations

import argparse

from gcs.ident.mavlink_run import run


def add_ident_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, help="the autopilot's MAVLink URL (udpin:0.0.0.0:14540, tcp:127.0.0.1:5760)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), required=True)
    p.add_argument("--out", required=True, help="CSV to write")
    p.add_argument("--hover", type=float, default=None, help="hover thrust 0..1 (default: the vehicle's parameter)")


def run_ident(args: argparse.Namespace) -> int:
    return run(args.connect, args.autopilot, args.out, args.hover)
