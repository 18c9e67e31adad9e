"""`tello-fleet calibrate DRONE --config FILE`: rc → velocity step tests under mocap; writes [calibration.DRONE].

The drone takes off through the drone link (djitellopy), the steps go out from an rc socket, poses come from
the mocap (mocap.kinds: Motive over NatNet by default, or --mocap-kind libmotioncapture --mocap-system vicon, …),
the gains and time constants are fitted (fleet.hub.calibrate) and written into FILE as the
TOML table [calibration.DRONE], replacing a table of that name and keeping the rest of the file. The drone
needs about 1.5 m of free space around it.

A real drone: --address IP[:PORT] and the mocap server (--mocap-server, --multicast, --local-ip); the rigid
body is the one named DRONE unless --body gives its id. --sim calibrates a simulated drone run in this process
(its values set with --param, e.g. gain_xy=0.8), its poses streamed by the fake Motive server with 0.5 mm
noise and read back by the mocap client: a dry run of the whole path.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager

from fleet.commands._options import positive_float, positive_int
from fleet.commands.sim_tellos import add_tello_param_option

SIM_MOCAP_NOISE_M = 0.0005  # OptiTrack-like position noise of the --sim dry run


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit a drone's rc gain and time constant by step tests", description=__doc__)
    p.add_argument("drone", metavar="DRONE", help="drone name (the [calibration.DRONE] table)")
    p.add_argument("--config", required=True, help="lab config TOML file to write the table into")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--address", help="a real drone's IP[:PORT] (port 8889 by default)")
    where.add_argument("--sim", action="store_true", help="calibrate a simulated drone (dry run)")
    p.add_argument("--axes", default="xy,z,yaw", help="comma-separated axes among xy, z, yaw (default all)")
    p.add_argument("--amplitude", type=positive_int, default=40, help="step size in rc units (default 40)")
    p.add_argument("--duration", type=positive_float, default=2.5, help="seconds each step is held")
    p.add_argument("--settle", type=positive_float, default=1.5, help="seconds of rc 0 before each step")
    p.add_argument("--mocap-kind", choices=("natnet", "libmotioncapture"), default="natnet", help="the mocap reader")
    p.add_argument("--mocap-system", default="optitrack", help="libmotioncapture's backend (vicon, qualisys, …)")
    p.add_argument("--mocap-server", default="127.0.0.1", help="the mocap host's IP (real drone)")
    p.add_argument("--multicast", default=None, metavar="GROUP", help="Motive's multicast group (default unicast)")
    p.add_argument("--local-ip", default="127.0.0.1", help="this host's IP on the mocap network")
    p.add_argument("--up-axis", choices=("y", "z"), default="y", help="the streamed up axis (Motive's default: y)")
    p.add_argument("--body", type=positive_int, default=None, help="rigid body id (default: the one named DRONE)")
    add_tello_param_option(p)
    p.set_defaults(run=run)


def parse_address(text: str) -> tuple[str, int]:
    """--address IP[:PORT] (port 8889 by default; IPv6 in brackets) → (host, port)."""
    from common.addresses import AddressError, parse_address
    from planner.errors import InputError

    try:
        return parse_address(text, 8889)
    except AddressError as exc:
        raise InputError(f"--address must be IP[:PORT], got {text!r}: {exc}") from None


def fly_steps(address, read_pose, plan):
    """Take off, run the step tests, land; returns the step records."""
    import time

    from fleet.hub.calibrate import run_step_tests
    from fleet.hub.drone_link import DroneLink
    from fleet.node.rc_sender import RcSender

    with DroneLink([address]) as link, RcSender((address.host, address.port)) as rc:
        link.connect()
        link.takeoff()
        rc.set_enabled(True)
        try:
            records = run_step_tests(plan, rc.send, read_pose, time.monotonic, time.sleep)
        finally:
            rc.set_enabled(False)
            link.land()
    return records


def body_of(source, drone: str, given: int | None) -> str | int:
    """The rigid body to read: --body's id, else the one named DRONE; InputError naming what the mocap has."""
    from planner.errors import InputError

    bodies = source.bodies()
    if given is not None:
        if given not in bodies:
            raise InputError(f"--body {given}: the mocap streams no such rigid body (have {bodies})")
        return given
    if drone not in bodies.values():
        raise InputError(f"no rigid body named {drone!r} in the mocap stream (have {bodies}); give --body")
    return drone


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from contextlib import ExitStack

    from fleet.hub.calibrate import (
        CalibrationPlan,
        calibration_values,
        check_writable,
        fit_axes,
        frame_pose_reader,
        write_calibration,
    )
    from fleet.hub.drone_link import DroneAddress, DroneLinkError
    from mocap.frame_source import SourceSpec
    from mocap.kinds import open_source

    plan = CalibrationPlan(
        axes=tuple(a.strip() for a in args.axes.split(",") if a.strip()),
        amplitude=args.amplitude,
        duration=args.duration,
        settle=args.settle,
    )
    check_writable(args.config, args.drone)
    with ExitStack() as stack:
        if args.sim:
            address, mocap = stack.enter_context(simulated_drone(args))
            spec = SourceSpec(command_port=mocap)  # both Y-up, Motive's default
        else:
            address = DroneAddress(args.drone, *parse_address(args.address))
            spec = SourceSpec(
                args.mocap_kind,
                args.mocap_server,
                args.local_ip,
                multicast_group=args.multicast,
                up_axis=args.up_axis,
                system=args.mocap_system,
            )
        source = open_source(spec)
        stack.callback(source.close)
        source.connect()  # MocapInputError naming the mocap when it does not answer
        source.start(lambda frame, recv_ns: None)  # latest() is all the step tests read
        deadline = time.monotonic() + 2.0  # a source that names bodies as it sees them (libmotioncapture)
        while source.latest() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        reader = frame_pose_reader(source, body_of(source, args.drone, args.body))
        try:
            records = fly_steps(address, reader, plan)
        except DroneLinkError as exc:
            print(f"tello-fleet calibrate: error: {exc}", file=sys.stderr)
            return 1
    axes = fit_axes(records)
    for cal in axes.values():
        unit = "rad/s" if cal.axis == "yaw" else "m/s"
        rmse = max(f.rmse for f in cal.fits)
        print(
            f"{args.drone} {cal.axis}: gain {cal.gain:.3f} {unit} at full stick, tau {cal.tau:.3f} s, "
            f"delay {cal.delay:.3f} s ({len(cal.fits)} steps, worst rms residual {rmse:.4f})"
        )
    write_calibration(args.config, args.drone, calibration_values(axes))
    print(f"wrote [calibration.{args.drone}] to {args.config}")
    return 0


@contextmanager
def simulated_drone(args: argparse.Namespace) -> Iterator[tuple[object, int]]:
    """A simulated drone named DRONE on UDP and its fake Motive server; yields (DroneAddress, command port)."""
    from fleet.commands.sim_tellos import tello_params
    from fleet.hub.drone_link import DroneAddress
    from mocap.fake_server import FakeNatNetServer, Faults
    from sim_backend.tello_sim import SimTellos, start_in_thread
    from sim_backend.world import World, line_start

    world = World([args.drone], line_start(1), params=tello_params(args.param, [args.drone]))
    noise = Faults(noise_std=SIM_MOCAP_NOISE_M)
    with SimTellos(world) as sim, FakeNatNetServer(world, command_port=0, data_port=0, faults=noise) as mocap:
        thread, stop = start_in_thread(sim)
        try:
            ep = sim.endpoints[0]
            yield DroneAddress(args.drone, ep.host, ep.port), mocap.command_port
        finally:
            stop.set()
            thread.join()
