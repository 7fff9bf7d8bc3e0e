"""A loopback Universal Robots controller that the real ur_rtde 1.6.5 client can drive.

It serves, on one bind address: RTDE (30004), the dashboard server (29999), the script port (30003, where ur_rtde
uploads its control script, whose register protocol is emulated here) and the Robotiq URCap gripper socket (63352).
A deterministic world (straight-line moves, a board with holes, parts at feeders) stands in for the arm.

Run: ``python -m tests.loopback.ur_controller --host 127.0.0.2 --world world.json [--die-after-moves N] [--log F]``.
It prints ``ready S`` once every port listens (S: its clock's zero on the host's monotonic clock); SIGUSR1 is a protective stop, SIGUSR2 an emergency stop, SIGTERM exits.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType

from tests.loopback.motion import WorldConfig
from tests.loopback.server import LoopbackServer

logger = logging.getLogger(__name__)


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--host", default="127.0.0.2", help="loopback address to bind every port on")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--world", type=Path, help="world description (JSON)")
    source.add_argument("--cell", type=Path, help="build the world from this cell config and --recipe")
    parser.add_argument("--recipe", type=Path, help="the component whose hole and feeder the world has (with --cell)")
    parser.add_argument(
        "--hole-offset-mm", type=float, nargs=2, default=None, help="true hole minus nominal (with --cell)"
    )
    parser.add_argument("--time-scale", type=float, default=1.0, help="motion runs this much faster (with --cell)")
    parser.add_argument("--die-after-moves", type=int, default=None, help="exit hard halfway through move N")
    parser.add_argument("--log", type=Path, default=None, help="debug log file (uploaded scripts are saved next to it)")
    return parser.parse_args(argv)


def _configure_logging(log_file: Path | None) -> None:
    root = logging.getLogger()
    root.setLevel(logging.DEBUG if log_file else logging.WARNING)
    stderr = logging.StreamHandler(sys.stderr)
    stderr.setLevel(logging.WARNING)
    stderr.setFormatter(logging.Formatter("loopback %(levelname)s %(message)s"))
    root.addHandler(stderr)
    if log_file is not None:
        handler = logging.FileHandler(log_file)
        handler.setFormatter(logging.Formatter("%(asctime)s %(threadName)s %(levelname)s %(message)s"))
        root.addHandler(handler)


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    _configure_logging(args.log)
    if args.world is not None:
        world = WorldConfig.from_dict(json.loads(args.world.read_text()))
    else:
        if args.recipe is None:
            raise SystemExit("--cell needs --recipe")
        from tests.loopback.world import DEFAULT_HOLE_OFFSET_MM, world_for

        offset = tuple(args.hole_offset_mm) if args.hole_offset_mm else DEFAULT_HOLE_OFFSET_MM
        world = WorldConfig.from_dict(world_for(args.recipe, args.cell, offset, args.time_scale))
    save_dir = args.log.parent if args.log else None
    server = LoopbackServer(args.host, world, args.die_after_moves, save_dir)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if signum == signal.SIGUSR1:
            server.controller.protective_stop()
        elif signum == signal.SIGUSR2:
            server.controller.emergency_stop()
        else:
            stop.set()

    for signum in (signal.SIGUSR1, signal.SIGUSR2, signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, on_signal)
    server.start()
    print(f"ready {server.controller.clock_origin_s!r}", flush=True)  # and where its clock's zero lies on the host's monotonic clock
    while not stop.is_set():
        time.sleep(0.05)
    logger.info("terminating")
    server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
