"""The dry run: simulated Tellos + fake mocap (`tello-fleet sim-tellos`, a subprocess), this process as the
manager, N planner processes — real processes and sockets, loopback only — then DIR/summary.json, the .rrd
(checked with `rerun rrd verify`) and plots.

Ground truth for collisions and rates: the fake Motive server streams the simulated world's true poses at
120 Hz, and the manager logs every frame it receives, so the recording's poses are the truth (frames the
manager never received are counted as missed).

Fault injection (`DryRunFaults`): faults of the simulated world go to sim-tellos (`--fault`, `--param`), in
simulator time — a drone's radio, battery or drift (it leaves the geofence for real), its body lost by the
mocap, a pause of the mocap stream — so the manager sees them only on the wire; planner faults send SIGKILL
(dead) or SIGSTOP (hung) to one planner process at a mission time. The summary's `sim_mission_start_s` is the
simulator time of the mission's start, to place the former.

Latency trace: sim-tellos writes DIR/rc-receipts.jsonl (every rc a simulated drone accepted, stamped on receipt)
and DIR/mocap-frames.jsonl (every mocap frame's transmit stamp); with the planners' diagnostics (the frame each
rc was planned on, stamped when sent) they give mocap frame → rc at the drone (bench/bench_fleet_latency.py).

Ports: the drone link binds two free UDP ports, not a real Tello's 8889/8890 (the simulated drones send their
state to the one given), so a dry run needs no fixed port of the host and two can run side by side.

Replay (`mocap_replay`): the manager reads its mocap from `tello-fleet fake-mocap --replay FILE` (a recorded
NatNet session) instead of the simulator's stream; the simulated drones still fly, so the flight is not the
recorded one, but every frame of the capture goes through the manager's mocap path.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fleet.hub.config import LabConfig, MocapConfig, dryrun_config
from fleet.hub.mission import Form, Land, MissionPlan, ShapeSource, TakeOff
from planner.errors import InputError
from planner.trajectory import Static

log = logging.getLogger(__name__)

CELL_SIZE = 0.024  # [m], as the lab mission's 2.4 m letters of 100 cells
SIM_START_S = 20.0
# A planner's first plan with a new shape builds its mean-shift stencil (≈ 0.2 s of CPU); ten of them at once
# on two cores stall ≈ 0.8 s, beyond the lab default of 0.5 s, so dry runs allow this much.
DRYRUN_FAILSAFE = {"planner_timeout_s": 1.5}  # sim-tellos prints its endpoints within this
_MOCAP_RE = re.compile(r"fake Motive on ([\d.]+):(\d+)")
_T0_RE = re.compile(r"simulator time 0 at monotonic ([\d.]+) s")
_REPLAY_RE = re.compile(r"\((\d+) frames .* command_port=(\d+)")
RC_RECEIPTS = "rc-receipts.jsonl"  # sim-tellos --rc-log, in the dry run's directory
MOCAP_FRAMES = "mocap-frames.jsonl"  # sim-tellos --frame-log


@dataclass(frozen=True)
class DryRunFaults:
    """Faults of a dry run.

    sim          : sim-tellos --fault specs in simulator time (seconds after sim-tellos started), e.g.
                   'tello2:silent_after=20', 'tello3:drift_vx=0.8,drift_after=12', 'tello1:untracked_after=12',
                   'mocap:pause_after=12,pause_for=4' (sim_backend.tello_sim.Faults, StreamFaults)
    sim_params   : sim-tellos --param [DRONE:]NAME=VALUE (how the simulated drones fly; after those of the config's
                   calibration, so they win)
    planner_kill / planner_stop : drone -> mission time [s] (0 = take-off done) when its planner gets SIGKILL / SIGSTOP
    """

    sim: tuple[str, ...] = ()
    sim_params: tuple[str, ...] = ()
    planner_kill: Mapping[str, float] = field(default_factory=dict)
    planner_stop: Mapping[str, float] = field(default_factory=dict)
    link: tuple[str, ...] = ()  # sim-tellos --link items: typical, bad, delay=MS,jitter=MS,loss=P[,burst=N]
    seed: int = 0  # sim-tellos --seed (loss faults and the radio)


def mission_of(letters: str, n: int, hold_s: float, spacing: float = 0.5, height: float = 1.0) -> MissionPlan:
    """Take off, form each letter in turn at (1.8, the start line's middle), holding it hold_s [s], land.
    The letters are 2.4 m tall for 10 drones, scaled by √(n/10) (at least 1.2 m), on CELL_SIZE cells (finer
    cells make the planners' mean-shift stencils slow to build)."""
    if not letters or not all(c.isalnum() for c in letters):
        raise InputError(f"--mission: letters must be letters or digits, got {letters!r}")
    size = max(1.2, 2.4 * math.sqrt(n / 10))
    centre = np.array([1.8, (n - 1) * spacing / 2])
    forms = [Form(ShapeSource(size, text=c, cell_size=CELL_SIZE), Static(centre, 0.0), hold_s) for c in letters]
    return MissionPlan.compile([TakeOff(height), *forms, Land()])


def build_config(
    cfg: LabConfig,
    endpoints: list[tuple[str, str, int]],
    mocap_port: int,
    hub: str,
    mission: MissionPlan | None,
    failsafe: Mapping[str, Any] = {},
    cert_dir: Path | None = None,
) -> LabConfig:
    """The dry-run LabConfig: `cfg` (fleet.hub.config.dryrun_config) with the simulator's endpoints (name, host,
    port), its mocap command port, the hub endpoint, the mission (None: the lab's S, Y, S, U), failsafe overrides
    and the certificate directory (None: the config's)."""
    by_name = {name: (host, port) for name, host, port in endpoints}
    drones = tuple(dataclasses.replace(d, host=by_name[d.name][0], port=by_name[d.name][1]) for d in cfg.drones)
    return dataclasses.replace(
        cfg,
        drones=drones,
        mocap=_fake_mocap(cfg.mocap, mocap_port),
        zenoh=(
            dataclasses.replace(cfg.zenoh, endpoint=hub)
            if cert_dir is None
            else dataclasses.replace(cfg.zenoh, endpoint=hub, cert_dir=str(cert_dir))
        ),
        mission=mission or cfg.mission,
        failsafe=dataclasses.replace(cfg.failsafe, **{**DRYRUN_FAILSAFE, **failsafe}),
    )


def _fake_mocap(lab: MocapConfig, port: int) -> MocapConfig:
    """The lab's [mocap] pointed at the fake Motive on loopback (unicast NatNet): a libmotioncapture lab reads it
    over NatNet here (its optitrack backend needs Motive's multicast; no other system has a stand-in)."""
    if lab.kind != "natnet":
        log.warning("the lab's mocap is %s %s: this dry run reads the fake Motive over NatNet", lab.kind, lab.system)
    return MocapConfig(command_port=port, up_axis="y")


def calibrated_response(cfg: LabConfig) -> tuple[str, ...]:
    """sim-tellos --param items that make each simulated drone fly as its `[calibration.<drone>]` table says."""
    from tello import response

    return tuple(
        f"{d.name}:{key}={value!r}" for d in cfg.drones for key, value in d.calibration.items() if key in response.KEYS
    )


def planner_faults(faults: DryRunFaults) -> Any:
    """A Manager on_tick that signals planners at their fault times (each once)."""
    pending = [(t, n, signal.SIGKILL) for n, t in faults.planner_kill.items()] + [
        (t, n, signal.SIGSTOP) for n, t in faults.planner_stop.items()
    ]

    def on_tick(manager: Any, t_mission: float) -> None:
        for item in [p for p in pending if t_mission >= p[0]]:
            pending.remove(item)
            log.warning("fault: %s to planner %s at t = %.1f s", signal.Signals(item[2]).name, item[1], t_mission)
            manager.supervisor.signal(item[1], item[2])

    return on_tick


def free_link_ports() -> tuple[int, int]:
    """Two free UDP ports for the drone link's (control, state) receivers: a dry run needs no fixed port of the
    host (a real Tello's 8889 and 8890 stay free for a lab flight, or another dry run)."""
    import socket

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for s in socks:
            s.bind(("", 0))
        return socks[0].getsockname()[1], socks[1].getsockname()[1]
    finally:
        for s in socks:
            s.close()


def sim_command(n: int, *args: str) -> list[str]:
    """`python -m fleet.cli sim-tellos --count N` on ephemeral drone ports, with `args`."""
    return [sys.executable, "-m", "fleet.cli", "sim-tellos", "--count", str(n), "--base-port", "0", *args]


def start_sim(
    n: int,
    out: Path,
    faults: DryRunFaults,
    state_port: int,
    params: tuple[str, ...] = (),
    layout: Path | None = None,
) -> tuple[subprocess.Popen, list[tuple[str, str, int]], int, float]:
    """Start `tello-fleet sim-tellos` (ephemeral drone ports, state to 127.0.0.1:state_port, fake mocap on a free
    port; its --param items: `params`, then the faults'); its endpoints, mocap port and time origin
    (time.monotonic() [s] at simulator time 0)."""
    cmd = sim_command(
        n,
        "--mocap-port",
        "0",
        "--state-port",
        str(state_port),
        "--rc-log",
        str(out / RC_RECEIPTS),
        "--frame-log",
        str(out / MOCAP_FRAMES),
    )
    if layout is not None:  # a lab's drones: names, start positions, mocap bodies
        cmd += ["--layout", str(layout)]
    for spec in faults.sim:
        cmd += ["--fault", spec]
    for spec in (*params, *faults.sim_params):
        cmd += ["--param", spec]
    for spec in faults.link:
        cmd += ["--link", spec]
    cmd += ["--seed", str(faults.seed)]
    err_path = out / "sim-tellos.log"
    with open(err_path, "wb") as err:
        # its own session: a Ctrl-C at the terminal reaches the manager alone, which lands the drones first
        proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, start_new_session=True
        )
    try:
        endpoints: list[tuple[str, ...]] = []
        deadline = time.monotonic() + SIM_START_S
        os.set_blocking(proc.stdout.fileno(), False)  # type: ignore[union-attr]
        buf = b""
        mocap_port = t0 = None
        while time.monotonic() < deadline and (len(endpoints) < n or mocap_port is None or t0 is None):
            if proc.poll() is not None:
                raise InputError(f"sim-tellos exited with {proc.returncode}: {err_path.read_text()[-500:]}")
            buf += proc.stdout.read() or b""  # type: ignore[union-attr]
            lines = buf.decode().splitlines()
            endpoints = [(a, *b.rsplit(":", 1)) for a, b in (ln.split() for ln in lines if len(ln.split()) == 2)]
            text = err_path.read_text()
            m, m0 = _MOCAP_RE.search(text), _T0_RE.search(text)
            mocap_port, t0 = int(m.group(2)) if m else None, float(m0.group(1)) if m0 else None
            time.sleep(0.05)
        if len(endpoints) < n or mocap_port is None or t0 is None:
            raise InputError(f"sim-tellos did not start {n} drones and the fake mocap within {SIM_START_S:g} s")
        return proc, [(name, host, int(port)) for name, host, port in endpoints], mocap_port, t0
    except BaseException:
        stop_sim(proc)
        raise


def start_replay(capture: Path, out: Path) -> tuple[subprocess.Popen, int, int]:
    """Start `tello-fleet fake-mocap --replay capture` on a free port; the process, its command port and the
    capture's frame count."""
    cmd = [sys.executable, "-m", "fleet.cli", "fake-mocap", "--replay", str(capture), "--command-port", "0"]
    with open(out / "fake-mocap.log", "wb") as err:
        # its own session: a Ctrl-C at the terminal reaches the manager alone, which lands the drones first
        proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, start_new_session=True
        )
    try:
        line = proc.stdout.readline().decode() if proc.stdout is not None else ""  # its ready line, or EOF
        m = _REPLAY_RE.search(line)
        if m is None:
            proc.wait(5.0)
            raise InputError(f"fake-mocap --replay {capture}: {(out / 'fake-mocap.log').read_text().strip()[-300:]}")
        return proc, int(m.group(2)), int(m.group(1))
    except BaseException:
        stop_sim(proc)
        raise


def stop_sim(proc: subprocess.Popen) -> int | None:
    """SIGINT, then SIGKILL after 5 s; the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(2.0)
    if proc.stdout is not None:
        proc.stdout.close()
    return proc.returncode


def server_frame_counts(frame_log: Path, first: int | None, last: int | None) -> dict[str, int]:
    """What the fake Motive server says it sent (its frame log): the frames from the first to the last one the
    manager received (all of which must have arrived), the frame numbers in that span it never sent (a stream
    pause, or a starved simulator that skipped ahead to keep its 120 Hz schedule: the manager counts them as
    missed, though nothing was lost on its side) and the frames sent before it listened or after it closed."""
    text = frame_log.read_text() if frame_log.exists() else ""
    frames = []
    for line in text.splitlines():  # a line cut by a full disk is skipped
        try:
            frames.append(int(json.loads(line)["frame"]))
        except (ValueError, KeyError, TypeError):
            continue
    if first is None or last is None:
        return {"mocap_frames_sent": 0, "mocap_frames_unsent": 0, "mocap_frames_sent_outside": len(frames)}
    inside = len({f for f in frames if first <= f <= last})
    return {
        "mocap_frames_sent": inside,
        "mocap_frames_unsent": last - first + 1 - inside,
        "mocap_frames_sent_outside": len(frames) - inside,
    }


def dry_run(
    n: int,
    out: Path,
    *,
    mission: MissionPlan | None = None,
    faults: DryRunFaults = DryRunFaults(),
    failsafe: Mapping[str, Any] = {},
    viewer: bool = False,
    hub: str | None = None,
    mocap_replay: Path | None = None,
    certs_dir: Path | None = None,
    console: Callable[[Any], contextlib.AbstractContextManager[Any]] | None = None,
    kernel: str = "numba",
    link_ports: tuple[int, int] | None = None,
    calibration: Mapping[str, Mapping[str, float]] = {},
    lab: LabConfig | None = None,
) -> dict[str, Any]:
    """Run the dry run and write its outputs to `out`; returns the summary (also DIR/summary.json).
    hub: the zenoh hub's endpoint (default: a free loopback tls/ port), for a caller that listens in;
    mocap_replay: a NatNet capture the manager reads its mocap from (see the module docstring);
    certs_dir: the lab certificates (fleet.wire.certs) of drones tello1..tello<n> (default: a throwaway CA and
    certificates made in DIR/certs) — every zenoh link of a dry run is mutual TLS, as in the lab;
    console(manager): a context manager around the flight (fleet.hub.console.watch);
    kernel: the planners' implementation (planner.plan.KERNELS);
    link_ports: the drone link's UDP (control, state) ports (default: free ones, free_link_ports);
    calibration: the config's `[calibration.<drone>]` tables (drone → key → value): the planners read them, and
    the simulated drones fly them (unless faults.sim_params say otherwise);
    lab: a lab's own config, flown as it is (drones at its start positions, its mission, arena, obstacles,
    calibration, planner and failsafe settings) with only its addresses replaced by the simulator's (n is its
    number of drones)."""
    from fleet.commands.sim_tellos import write_layout
    from fleet.hub import recording
    from fleet.hub.flight_report import write_report
    from fleet.hub.manager import Manager, ManagerOptions
    from fleet.wire import bus, certs

    base = dryrun_config(n, calibration=calibration) if lab is None else lab
    n = len(base.drones)
    out.mkdir(parents=True, exist_ok=True)
    layout = None
    if lab is not None:
        layout = out / "layout.json"
        write_layout(layout, lab.drones)
    if certs_dir is None:
        certs_dir = out / "certs"
        certs.create(certs_dir, base.names)
    link_ports = link_ports or free_link_ports()
    sim, endpoints, mocap_port, sim_t0 = start_sim(n, out, faults, link_ports[1], calibrated_response(base), layout)
    replay, replay_frames = None, None
    try:
        if mocap_replay is not None:
            replay, mocap_port, replay_frames = start_replay(mocap_replay, out)
        cfg = build_config(base, endpoints, mocap_port, hub or bus.free_endpoint(), mission, failsafe, certs_dir)
        options = ManagerOptions(
            out, viewer=viewer, on_tick=planner_faults(faults), planner_args=("--kernel", kernel), link_ports=link_ports
        )
        manager = Manager(cfg, options)
        t_start = time.monotonic()
        with console(manager) if console is not None else contextlib.nullcontext():
            result = manager.run()
        wall = time.monotonic() - t_start
    finally:
        sim_code = stop_sim(sim)
        replay_code = None if replay is None else stop_sim(replay)
    ok, text = recording.verify_rrd(result.rrd)
    result.counts.update(
        server_frame_counts(
            out / MOCAP_FRAMES, result.counts.get("mocap_first_frame"), result.counts.get("mocap_last_frame")
        )
    )
    extra = {
        **result.outcome_fields(),
        "wall_s": wall,
        "sim_exit_code": sim_code,
        "rrd": result.rrd.name,
        "rrd_verified": ok,
        "rrd_verify_output": text[-300:],
        "preflight": [dataclasses.asdict(r) for r in result.preflight],
        **result.counts,
        "mission_s": cfg.mission.duration,
        "resources": result.resources,
        "sim_mission_start_s": None if manager.mission_t0 is None else manager.mission_t0 - sim_t0,
        "link": result.link,
        "events": result.events,
    }
    if mocap_replay is not None:
        extra.update(mocap_replay=str(mocap_replay), mocap_replay_frames=replay_frames, replay_exit_code=replay_code)
    return write_report(out, result.data, cfg.planner.params.r_a, extra)


def spawned_dry_run(n: int, out: Path, **kwargs: Any) -> dict[str, Any]:
    """dry_run in a fresh spawned process: djitellopy keeps UDP 8889/8890 bound for its process's life, so a
    caller that runs several dry runs (tests) must not hold them itself."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(dry_run, n, out, **kwargs).result()
