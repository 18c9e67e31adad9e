"""Simulated Tellos over UDP with plain sockets (no djitellopy): replies, state stream, faults, the rc sender."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from fleet.hub.drone_link import DroneAddress, DroneLink
from fleet.node.rc_sender import RcSender
from planner.errors import InputError
from sim_backend.tello_model import Mode, TelloParams
from sim_backend.tello_sim import Faults, SimTellos, parse_fault, start_in_thread
from sim_backend.world import World, line_start

QUICK = TelloParams(takeoff_height=0.3, climb_speed=0.6, land_speed=0.6)  # short takeoffs keep tests fast


@contextmanager
def running(n: int = 1, params: TelloParams = QUICK, faults: dict | None = None) -> Iterator[tuple]:
    """A served SimTellos, a state receiver on 127.0.0.1 and a client socket; all closed afterwards."""
    world = World([f"tello{k + 1}" for k in range(n)], line_start(n), params=params)
    state_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        state_rx.bind(("127.0.0.1", 0))
        client.bind(("127.0.0.1", 0))
        state_rx.settimeout(1.0)
        client.settimeout(3.0)
        with SimTellos(world, state_addr=state_rx.getsockname(), faults=faults, seed=1) as sim:
            thread, stop = start_in_thread(sim)
            try:
                yield world, sim, client, state_rx
            finally:
                stop.set()
                thread.join(timeout=2.0)
                assert not thread.is_alive()
    finally:
        state_rx.close()
        client.close()


def ask(client: socket.socket, sim: SimTellos, text: bytes, i: int = 0) -> bytes:
    ep = sim.endpoints[i]
    client.sendto(text, (ep.host, ep.port))
    data, addr = client.recvfrom(1024)
    assert addr == (ep.host, ep.port)  # answered from the drone's own address
    return data


def test_tello_udp_session_and_refusals() -> None:
    with running() as (world, sim, client, _):
        assert ask(client, sim, b"command") == b"ok"
        assert ask(client, sim, b"rc 0 20 0 0") == b"error Not joystick"  # rc before takeoff
        assert ask(client, sim, b"forward 50") == b"error"
        assert ask(client, sim, b"sdk?") == b"20"
        assert ask(client, sim, b"sn?") == b"0TQZSIM0000001"
        assert ask(client, sim, b"takeoff") == b"ok"
        assert Mode(world.state.mode[0]) is Mode.FLYING
        assert ask(client, sim, b"takeoff") == b"error"  # already airborne
        assert ask(client, sim, b"land") == b"ok" and world.pose(0)[0][2] == 0.0


def test_tello_udp_malformed_datagrams_get_error_and_change_nothing() -> None:
    with running() as (world, sim, client, _):
        ask(client, sim, b"command")
        ask(client, sim, b"takeoff")
        client.sendto(b"rc 0 40 0 0", (sim.endpoints[0].host, sim.endpoints[0].port))
        time.sleep(0.1)
        before = world.state
        bad = [b"rc 0 400 0 0", b"rc 0 40", b"\xff\x00\x01", b"jump 3", b"forward", b"cw ninety", b" "]
        for datagram in bad:
            assert ask(client, sim, datagram) == b"error"
        after = world.state
        assert sim.counters[0].malformed == len(bad)
        assert after.rc[0].tolist() == [0, 40, 0, 0] and after.mode[0] == before.mode[0] == Mode.FLYING
        assert after.last_cmd[0] == before.last_cmd[0]  # refused datagrams do not count as commands


def test_tello_udp_state_at_10_hz_from_the_drone_address_after_command() -> None:
    with running(2) as (world, sim, client, state_rx):
        with pytest.raises(TimeoutError):
            state_rx.settimeout(0.3)
            state_rx.recvfrom(1024)  # nothing before `command`
        ask(client, sim, b"command", i=1)
        state_rx.settimeout(1.0)
        arrivals, sources = [], set()
        while not arrivals or arrivals[-1] - arrivals[0] < 1.0:
            data, addr = state_rx.recvfrom(1024)
            arrivals.append(time.monotonic())
            sources.add(addr)
            assert data.startswith(b"mid:") and data.endswith(b";\r\n")
        assert sources == {(sim.endpoints[1].host, sim.endpoints[1].port)}
        assert 10 <= len(arrivals) - 1 <= 11  # packets after the first within its second (10 at 10 Hz)
        assert np.median(np.diff(arrivals)) == pytest.approx(0.1, abs=0.01)


def test_tello_udp_auto_land_after_configured_silence() -> None:
    with running(params=TelloParams(takeoff_height=0.3, climb_speed=0.6, land_speed=0.6, command_timeout=1.0)) as (
        world,
        sim,
        client,
        _,
    ):
        ask(client, sim, b"command")
        ask(client, sim, b"takeoff")
        client.sendto(b"rc 0 30 0 0", (sim.endpoints[0].host, sim.endpoints[0].port))
        time.sleep(0.7)
        assert Mode(world.state.mode[0]) is Mode.FLYING and world.state.v[0, 0] > 0.2
        time.sleep(0.6)
        assert Mode(world.state.mode[0]) in (Mode.LANDING, Mode.LANDED)


def test_tello_udp_emergency_over_udp_gets_no_reply() -> None:
    with running() as (world, sim, client, _):
        ask(client, sim, b"command")
        ask(client, sim, b"takeoff")
        client.settimeout(0.3)
        with pytest.raises(TimeoutError):
            ask(client, sim, b"emergency")
        time.sleep(0.4)
        assert Mode(world.state.mode[0]) is Mode.LANDED


def test_tello_udp_loss_fault_drops_about_that_share() -> None:
    with running(faults={"tello1": Faults(loss=0.5)}) as (_, sim, client, _):
        ep = sim.endpoints[0]
        for _ in range(200):
            client.sendto(b"battery?", (ep.host, ep.port))
            time.sleep(0.0005)
        client.settimeout(0.3)
        answered = 0
        try:
            for _ in range(200):
                client.recvfrom(64)
                answered += 1
        except TimeoutError:
            pass
        assert 70 <= answered <= 130
        assert sim.counters[0].received == 200 and sim.counters[0].lost == 200 - answered


def test_tello_udp_silent_fault_stops_replies_and_state() -> None:
    with running(faults={"tello1": Faults(silent_after=0.6)}) as (_, sim, client, state_rx):
        assert ask(client, sim, b"command") == b"ok"
        state_rx.recvfrom(1024)
        time.sleep(0.7)
        client.settimeout(0.3)
        with pytest.raises(TimeoutError):
            ask(client, sim, b"battery?")
        while True:  # drain what was sent before the silence, then nothing more
            try:
                state_rx.settimeout(0.3)
                state_rx.recvfrom(1024)
            except TimeoutError:
                break
        assert sim.counters[0].lost >= 1


def test_tello_udp_rc_sender_gate_rate_limit_and_final_zero() -> None:
    with running() as (world, sim, client, _):
        ask(client, sim, b"command")
        ep = sim.endpoints[0]
        with RcSender((ep.host, ep.port), max_rate_hz=20.0) as sender:
            sender.set_enabled(True)
            assert sender.send((0, 30, 0, 0))  # landed: the drone answers "error Not joystick" to this socket
            time.sleep(0.2)
            sender.send((0, 30, 0, 0))
            assert sender.stats.replies >= 1 and sender.stats.last_reply == "error Not joystick"
            ask(client, sim, b"takeoff")
            sender.set_enabled(False)  # sends one rc 0 0 0 0: let it land before counting
            time.sleep(0.05)
            received, sent = sim.counters[0].received, sender.stats.sent
            assert not sender.send((0, 30, 0, 0)) and sender.stats.gated == 1
            sender.set_enabled(True)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:  # 200 calls/s against a 20 Hz limit
                sender.send((0, 30, 0, 0))
                time.sleep(0.005)
            time.sleep(0.05)
            got = sim.counters[0].received - received
            assert 18 <= got <= 22 and got == sender.stats.sent - sent
            assert sender.stats.rate_limited > 100
            assert world.state.rc[0].tolist() == [0, 30, 0, 0]
            sender.set_enabled(False)  # closing the gate stops the persisting rc
            time.sleep(0.05)
            assert world.state.rc[0].tolist() == [0, 0, 0, 0]


def test_tello_udp_bad_configuration_names_the_culprit() -> None:
    world = World(["tello1"], line_start(1))
    with pytest.raises(InputError, match="unknown drones"):
        SimTellos(world, faults={"tello9": Faults()})
    with pytest.raises(InputError, match="loss"):
        Faults(loss=1.5)
    with pytest.raises(InputError, match="not key=value"):
        parse_fault("tello1:volume=3")
    assert parse_fault("tello2:loss=0.2,battery=8") == ("tello2", Faults(loss=0.2, battery=8.0))
    with pytest.raises(InputError, match="rc sticks"), RcSender(("127.0.0.2", 9)) as sender:
        sender.send((0, 101, 0, 0))
    with pytest.raises(InputError, match="drone 'x' at tello.local:8889: the host must be an IP literal"):
        DroneLink([DroneAddress("x", "tello.local")])  # refused before djitellopy binds anything
    with pytest.raises(InputError, match="one IP per drone"):
        DroneLink([DroneAddress("a", "127.0.0.2", 1), DroneAddress("b", "127.0.0.2", 2)])


def test_link_error_survives_pickling_with_every_failure() -> None:
    """A dry run's link error crosses a process pool (bench, tests): it must unpickle with its failures."""
    import pickle

    from fleet.hub.drone_link import DroneLinkError

    err = pickle.loads(pickle.dumps(DroneLinkError({"tello1": "tello1: no reply to 'command'", "tello2": "x"})))
    assert err.failures == {"tello1": "tello1: no reply to 'command'", "tello2": "x"}
    assert str(err) == "tello1: no reply to 'command'; x"
