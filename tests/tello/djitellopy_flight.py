"""Fly simulated Tellos through unmodified djitellopy; run as a subprocess by test_tello_djitellopy.py.

djitellopy binds UDP 8889/8890 on all interfaces in its first Tello(), so this runs in its own process. Prints
one JSON line with what it measured (or {"skip": reason} when the ports are taken).
"""

from __future__ import annotations

import json
import math
import socket
import sys
import time

import numpy as np

from fleet.hub.drone_link import DroneAddress, DroneLink, DroneLinkError
from fleet.node.rc_sender import RcSender
from sim_backend.tello_model import Mode, TelloParams
from sim_backend.tello_sim import SimTellos, start_in_thread
from sim_backend.world import World, line_start


def ports_free() -> str | None:
    for port in (8889, 8890):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("", port))
        except OSError as exc:
            return f"UDP {port} is taken ({exc})"
        finally:
            s.close()
    return None


def single_drone(world: World, sim: SimTellos) -> dict:
    """Plain djitellopy on drone 0 (facing +x): connect, state, takeoff, rc, battery, land."""
    from djitellopy import Tello

    ep = sim.endpoints[0]
    t = Tello(ep.host)
    t.address = (ep.host, ep.port)
    out: dict = {}
    try:
        t.connect()
        out["state_bat"], out["state_h0"], out["state_yaw"] = t.get_battery(), t.get_height(), t.get_yaw()
        t.takeoff()
        time.sleep(0.25)
        out["h_after_takeoff"] = t.get_height()
        p0 = world.pose(0)[0]
        for _ in range(40):  # 2 s of forward stick at 20 Hz
            t.send_rc_control(0, 50, 0, 0)
            time.sleep(0.05)
        t.send_rc_control(0, 0, 0, 0)
        time.sleep(0.3)
        out["moved"] = (world.pose(0)[0] - p0).tolist()
        out["vgx_seen"] = t.get_speed_x()
        out["battery_query"] = t.query_battery()
        out["sdk"], out["sn"] = t.query_sdk_version(), t.query_serial_number()
        t.land()
        time.sleep(0.25)
        out["h_after_land"], out["mode_after_land"] = t.get_height(), int(world.state.mode[0])
    finally:
        t.end()
    return out


def three_drones(world: World, sim: SimTellos) -> dict:
    """The drone link on all three at once, keep-alive across a short command timeout, rc from RcSenders."""
    drones = [DroneAddress(ep.name, ep.host, ep.port) for ep in sim.endpoints]
    out: dict = {}
    with DroneLink(drones, timeout_s=2, keepalive_s=1.0) as link:
        t0 = time.monotonic()
        link.connect()
        link.takeoff()
        out["takeoff_all_s"] = time.monotonic() - t0
        time.sleep(5.0)  # longer than the simulated 4 s command timeout: only the keep-alive holds them up
        out["modes_after_idle"] = [int(m) for m in world.state.mode]
        p0 = world.state.p.copy()
        senders = [RcSender((d.host, d.port)) for d in drones]
        try:
            for s in senders:
                s.set_enabled(True)
            for _ in range(30):
                for s in senders:
                    s.send((0, 40, 0, 0))
                time.sleep(0.05)
        finally:
            for s in senders:
                s.close()  # closes the gate: rc 0 0 0 0
        time.sleep(0.5)
        out["moved"] = (world.state.p - p0).tolist()
        out["batteries"] = [link.battery(d.name) for d in drones]
        out["status"] = {n: [s.connected, s.flying] for n, s in link.status().items()}
        link.land()
        out["modes_after_land"] = [int(m) for m in world.state.mode]
    return out


def dead_drone() -> dict:
    t0 = time.monotonic()
    try:
        with DroneLink([DroneAddress("ghost", "127.0.0.250", 9)], timeout_s=1, retries=1) as link:
            link.connect()
    except DroneLinkError as exc:
        return {"error": str(exc), "failures": exc.failures, "seconds": time.monotonic() - t0}
    return {"error": None}


def main() -> int:
    reason = ports_free()
    if reason:
        print(json.dumps({"skip": reason}))
        return 0
    params = TelloParams(command_timeout=4.0)
    world = World(["tello1", "tello2", "tello3"], line_start(3), np.array([0.0, math.pi / 2, math.pi]), params)
    with SimTellos(world, state_addr=("127.0.0.1", 8890)) as sim:
        thread, stop = start_in_thread(sim)
        try:
            # the drone link (its own receivers) first: plain djitellopy's threads keep the ports for the process
            result = {"three": three_drones(world, sim), "dead": dead_drone()}
            result["single"] = single_drone(world, sim)
        finally:
            stop.set()
            thread.join(timeout=2.0)
    result["landed"] = int(Mode.LANDED)
    result["flying"] = int(Mode.FLYING)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
