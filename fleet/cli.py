"""The `tello-fleet` command: one subcommand per module in `fleet.commands`, errors as one line and exit code 2."""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import sys
from collections.abc import Sequence

# Before numpy loads: OpenBLAS's threads spin on every core as numpy and scipy load them (0.3 s of CPU a process on
# this 2-core machine, taken from the simulator's writer process and the planners); the matrices here are tiny.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from common.errors import InputError

# name -> module; each module defines register(subparsers) and sets `run` as the parser default.
COMMANDS: dict[str, str] = {
    "sim": "fleet.commands.sim",
    "compare": "fleet.commands.compare",
    "sweep": "fleet.commands.sweep",
    "fake-mocap": "fleet.commands.fake_mocap",
    "mocap-record": "fleet.commands.mocap_record",
    "sim-tellos": "fleet.commands.sim_tellos",
    "calibrate": "fleet.commands.calibrate",
    "init": "fleet.commands.init",
    "certs": "fleet.commands.certs",
    "planner": "fleet.commands.planner",
    "dryrun": "fleet.commands.dryrun",
    "fly": "fleet.commands.fly",
    "replay": "fleet.commands.replay",
}


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are a single line naming the culprit (exit code 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="tello-fleet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=OneLineParser)
    for module in COMMANDS.values():
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command; argv None: this process is the program (its arguments are sys.argv) and ends after it."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except InputError as exc:  # mocap's MocapInputError too
        print(f"tello-fleet {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tello-fleet {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if argv is None:
            # the interpreter's last collection would walk every object left (numba's types and compiled code,
            # the run's arrays): 0.3-0.5 s after the numba kernel; frozen, they are left to the exit
            gc.freeze()


if __name__ == "__main__":
    sys.exit(main())
