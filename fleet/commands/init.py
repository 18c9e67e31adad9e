"""`tello-fleet init [FILE]`: write a commented example lab config (default lab.toml) and check that it loads.

It names N drones on a 0.5 m line along +y and the lab's default mission (form S, Y, S, U, then land).
--sim fills in the addresses of `tello-fleet sim-tellos` and a loopback mocap, for a dry run; otherwise the
addresses are placeholders (192.168.1.x) to edit. An existing file is kept unless --force is given.
It also makes the lab's certificates in the config's cert_dir (`tello-fleet certs`; an existing CA is kept).
"""

from __future__ import annotations

import argparse

from fleet.commands._options import positive_float, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("init", help="write a commented example lab config", description=__doc__)
    p.add_argument("file", nargs="?", default="lab.toml", help="where to write it (default lab.toml)")
    p.add_argument("--drones", type=positive_int, default=10, help="number of drones (default 10)")
    p.add_argument("--spacing", type=positive_float, default=0.5, help="start line spacing along +y [m]")
    p.add_argument("--sim", action="store_true", help="addresses of `tello-fleet sim-tellos` (dry run)")
    p.add_argument("--base-port", type=positive_int, default=12001, help="with --sim: port of the first drone")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fleet.commands.certs import hub_host
    from fleet.hub.config import example_text, loads
    from fleet.wire import certs
    from planner.errors import InputError

    path = Path(args.file)
    if path.exists() and not args.force:
        raise InputError(f"{path} exists; use --force to overwrite it")
    text = example_text(args.drones, sim=args.sim, spacing=args.spacing, base_port=args.base_port)
    cfg = loads(text, str(path), path.parent)  # what is written must load
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    certs.create(cfg.zenoh.cert_dir, cfg.names, hosts=[*certs.DEFAULT_HOSTS, hub_host(cfg.zenoh.endpoint)])
    print(
        f"wrote {path}: {len(cfg.drones)} drones, mission of {len(cfg.mission.steps)} steps "
        f"({cfg.mission.duration:g} s in the air); certificates in {cfg.zenoh.cert_dir}"
    )
    return 0
