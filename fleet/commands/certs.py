"""`tello-fleet certs DIR`: make the lab's CA and the certificates of every bus role in DIR (fleet.wire.certs).

The manager's (the hub's; its subjectAltName names localhost, 127.0.0.1, the config's hub host and every --host),
the observer's, and one planner certificate per drone of --config and per --drone. A CA already in DIR is kept
and signs the new certificates (re-running this rotates them); --new-ca replaces it too (then every certificate
of the lab must be copied again). Private keys are written 0600. `tello-fleet init` runs this for its config.
"""

from __future__ import annotations

import argparse

from fleet.commands._options import positive_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certs", help="make the lab CA and the bus certificates", description=__doc__)
    p.add_argument("dir", help="the certificate directory (the lab config's [zenoh] cert_dir)")
    p.add_argument("--config", metavar="FILE", help="a lab config: its drones and hub host")
    p.add_argument("--drone", action="append", default=[], metavar="NAME", help="a drone (repeatable)")
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="HOST",
        help="another name or address of the hub host (repeatable)",
    )
    p.add_argument("--days", type=positive_float, default=365.0, help="validity [days] (default 365)")
    p.add_argument("--new-ca", action="store_true", help="replace the CA too")
    p.set_defaults(run=run)


def hub_host(endpoint: str) -> str:
    """The host of a zenoh endpoint 'proto/HOST:PORT' (IPv6 brackets removed)."""
    return endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")


def run(args: argparse.Namespace) -> int:
    from fleet.wire import certs
    from planner.errors import InputError

    drones, hosts = list(args.drone), [*certs.DEFAULT_HOSTS, *args.host]
    if args.config:
        from fleet.hub.config import load

        cfg = load(args.config)
        drones = [*cfg.names, *drones]
        hosts.append(hub_host(cfg.zenoh.endpoint))
    if not drones:
        raise InputError("name the drones: --config FILE or --drone NAME")
    written = certs.create(
        args.dir, list(dict.fromkeys(drones)), hosts=list(dict.fromkeys(hosts)), days=args.days, new_ca=args.new_ca
    )
    print(
        f"wrote {len(written)} certificates to {args.dir} (CA {args.dir}/ca.pem; keys 0600; valid {args.days:g} days)"
    )
    return 0
