"""The dry run: simulated Tellos + fake mocap (`tello-fleet sim-tellos`, a subprocess), this process as the
manager, N planner processes — real processes and sockets, loopback only — then DIR/summary.json, the .rrd
(checked with `rerun rrd verify`) and plots.

Ground truth for collisions and rates: the fake NatNet server streams the simulated world's true poses at
120 Hz, and the manager logs every frame it receives, so the recording's poses are the truth (frames the
manager never received are counted as missed).

Fault injection (`DryRunFaults`): faults of the simulated drones go to sim-tellos (`--fault`, `--param`);
mocap faults (a stream pause, a body losing tracking, a pose offset that puts a drone outside the geofence)
are applied to the frames as the manager's NatNet client hands them on, in mission time; planner faults
send SIGKILL (dead) or SIGSTOP (hung) to one planner process at a mission time.

Latency trace: sim-tellos writes DIR/rc-receipts.jsonl (every rc a simulated drone accepted, stamped on receipt)
and DIR/mocap-frames.jsonl (every mocap frame's transmit stamp); with the planners' diagnostics (the frame each
rc was planned on, stamped when sent) they give mocap frame → rc at the drone (bench/bench_fleet_latency.py).
"""

from __future__ import annotations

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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fleet.config import LabConfig, dryrun_config
from fleet.mission import Form, Land, MissionPlan, ShapeSource, TakeOff
from planner.errors import InputError
from planner.trajectory import Static

log = logging.getLogger(__name__)

CELL_SIZE = 0.024  # [m], as the lab mission's 2.4 m letters of 100 cells
SIM_START_S = 20.0
# A planner's first plan with a new shape builds its mean-shift stencil (≈ 0.2 s of CPU); ten of them at once
# on two cores stall ≈ 0.8 s, beyond the lab default of 0.5 s, so dry runs allow this much.
DRYRUN_FAILSAFE = {"planner_timeout_s": 1.5}  # sim-tellos prints its endpoints within this
_MOCAP_RE = re.compile(r"fake NatNet on ([\d.]+):(\d+)")
RC_RECEIPTS = "rc-receipts.jsonl"  # sim-tellos --rc-log, in the dry run's directory
MOCAP_FRAMES = "mocap-frames.jsonl"  # sim-tellos --frame-log


@dataclass(frozen=True)
class DryRunFaults:
    """Faults of a dry run; times are mission times [s] (0 = take-off done), windows [t0, t1).

    sim          : sim-tellos --fault specs, e.g. 'tello2:silent_after=20' (seconds after the simulator started)
    sim_params   : sim-tellos --param NAME=VALUE (all simulated drones)
    mocap_pause  : no mocap frame reaches the manager in this window
    lose_body    : drone -> window in which its body is untracked
    offset       : drone -> (from t, (dx, dy, dz) [m]) added to its mocap position from t on
    planner_kill / planner_stop : drone -> t when its planner gets SIGKILL / SIGSTOP
    """

    sim: tuple[str, ...] = ()
    sim_params: tuple[str, ...] = ()
    mocap_pause: tuple[float, float] | None = None
    lose_body: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    offset: Mapping[str, tuple[float, tuple[float, float, float]]] = field(default_factory=dict)
    planner_kill: Mapping[str, float] = field(default_factory=dict)
    planner_stop: Mapping[str, float] = field(default_factory=dict)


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


def build_config(n: int, endpoints: list[tuple[str, str, int]], mocap_port: int, hub: str,
                 mission: MissionPlan | None, failsafe: Mapping[str, Any] = {}) -> LabConfig:
    """The dry-run LabConfig: fleet.config.dryrun_config(n) with the simulator's endpoints (name, host, port),
    its mocap command port, the hub endpoint, the mission (None: the lab's S, Y, S, U) and failsafe overrides."""
    cfg = dryrun_config(n)
    by_name = {name: (host, port) for name, host, port in endpoints}
    drones = tuple(dataclasses.replace(d, host=by_name[d.name][0], port=by_name[d.name][1]) for d in cfg.drones)
    return dataclasses.replace(
        cfg, drones=drones, mocap=dataclasses.replace(cfg.mocap, command_port=mocap_port),
        zenoh=dataclasses.replace(cfg.zenoh, endpoint=hub), mission=mission or cfg.mission,
        failsafe=dataclasses.replace(cfg.failsafe, **{**DRYRUN_FAILSAFE, **failsafe}),
    )


class FrameFaults:
    """The mocap faults of DryRunFaults as a Manager frame_filter (needs the manager for the mission time)."""

    def __init__(self, faults: DryRunFaults, names: tuple[str, ...], bodies: Mapping[str, int]) -> None:
        self.faults, self.names, self.bodies = faults, names, bodies
        self.manager: Any = None

    def __call__(self, frame: Any, recv_ns: int) -> Any:
        t0 = None if self.manager is None else self.manager.mission_t0
        if t0 is None:
            return frame
        t = recv_ns / 1e9 - t0
        f = self.faults
        if f.mocap_pause is not None and f.mocap_pause[0] <= t < f.mocap_pause[1]:
            return None
        lost = {self.bodies[n] for n, (a, b) in f.lose_body.items() if a <= t < b}
        shift = {self.bodies[n]: np.array(d) for n, (a, d) in f.offset.items() if t >= a}
        if not lost and not shift:
            return frame
        bodies = []
        for rb in frame.rigid_bodies:
            if rb.id in lost:
                rb = dataclasses.replace(rb, tracking_valid=False)
            elif rb.id in shift:
                rb = dataclasses.replace(rb, position=tuple(np.asarray(rb.position) + shift[rb.id]))
            bodies.append(rb)
        return dataclasses.replace(frame, rigid_bodies=tuple(bodies))


def planner_faults(faults: DryRunFaults) -> Any:
    """A Manager on_tick that signals planners at their fault times (each once)."""
    pending = [(t, n, signal.SIGKILL) for n, t in faults.planner_kill.items()] + \
              [(t, n, signal.SIGSTOP) for n, t in faults.planner_stop.items()]

    def on_tick(manager: Any, t_mission: float) -> None:
        for item in [p for p in pending if t_mission >= p[0]]:
            pending.remove(item)
            log.warning("fault: %s to planner %s at t = %.1f s", signal.Signals(item[2]).name, item[1], t_mission)
            manager.supervisor.signal(item[1], item[2])

    return on_tick


def start_sim(n: int, out: Path, faults: DryRunFaults) -> tuple[subprocess.Popen, list[tuple[str, str, int]], int]:
    """Start `tello-fleet sim-tellos` (ephemeral drone ports, fake mocap on a free port); its endpoints and mocap port."""
    cmd = [sys.executable, "-m", "fleet.cli", "sim-tellos", "--count", str(n), "--base-port", "0", "--mocap-port", "0",
           "--rc-log", str(out / RC_RECEIPTS), "--frame-log", str(out / MOCAP_FRAMES)]
    for spec in faults.sim:
        cmd += ["--fault", spec]
    for spec in faults.sim_params:
        cmd += ["--param", spec]
    err_path = out / "sim-tellos.log"
    with open(err_path, "wb") as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err)
    try:
        endpoints = []
        deadline = time.monotonic() + SIM_START_S
        os.set_blocking(proc.stdout.fileno(), False)  # type: ignore[union-attr]
        buf = b""
        mocap_port = None
        while time.monotonic() < deadline and (len(endpoints) < n or mocap_port is None):
            if proc.poll() is not None:
                raise InputError(f"sim-tellos exited with {proc.returncode}: {err_path.read_text()[-500:]}")
            buf += proc.stdout.read() or b""  # type: ignore[union-attr]
            lines = buf.decode().splitlines()
            endpoints = [(a, *b.rsplit(":", 1)) for a, b in (ln.split() for ln in lines if len(ln.split()) == 2)]
            m = _MOCAP_RE.search(err_path.read_text())
            mocap_port = int(m.group(2)) if m else None
            time.sleep(0.05)
        if len(endpoints) < n or mocap_port is None:
            raise InputError(f"sim-tellos did not start {n} drones and the fake mocap within {SIM_START_S:g} s")
        return proc, [(name, host, int(port)) for name, host, port in endpoints], mocap_port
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
    """What the fake NatNet server says it sent (its frame log): the frames from the first to the last one the
    manager received (all of which must have arrived), and those sent before it listened or after it closed."""
    text = frame_log.read_text() if frame_log.exists() else ""
    frames = [json.loads(line)["frame"] for line in text.splitlines() if line.strip()]
    if first is None or last is None:
        return {"mocap_frames_sent": 0, "mocap_frames_sent_outside": len(frames)}
    inside = sum(first <= f <= last for f in frames)
    return {"mocap_frames_sent": inside, "mocap_frames_sent_outside": len(frames) - inside}


def dry_run(n: int, out: Path, *, mission: MissionPlan | None = None, faults: DryRunFaults = DryRunFaults(),
            failsafe: Mapping[str, Any] = {}, viewer: bool = False, hub: str | None = None) -> dict[str, Any]:
    """Run the dry run and write its outputs to `out`; returns the summary (also DIR/summary.json).
    hub: the zenoh hub's endpoint (default: a free loopback port), for a caller that listens in."""
    from fleet.flight_report import write_report
    from fleet.manager import Manager, ManagerOptions

    from fleet import bus, recording

    out.mkdir(parents=True, exist_ok=True)
    sim, endpoints, mocap_port = start_sim(n, out, faults)
    try:
        cfg = build_config(n, endpoints, mocap_port, hub or bus.free_endpoint(), mission, failsafe)
        frame_faults = FrameFaults(faults, cfg.names, {d.name: k + 1 for k, d in enumerate(cfg.drones)})
        manager = Manager(cfg, ManagerOptions(out, viewer=viewer, frame_filter=frame_faults,
                                              on_tick=planner_faults(faults)))
        frame_faults.manager = manager
        t_start = time.monotonic()
        result = manager.run()
        wall = time.monotonic() - t_start
    finally:
        sim_code = stop_sim(sim)
    ok, text = recording.verify_rrd(result.rrd)
    result.counts.update(server_frame_counts(out / MOCAP_FRAMES, result.counts.get("mocap_first_frame"),
                                             result.counts.get("mocap_last_frame")))
    extra = {
        "exit_code": result.code, "wall_s": wall, "sim_exit_code": sim_code, "rrd": result.rrd.name,
        "rrd_verified": ok, "rrd_verify_output": text[-300:],
        "preflight": [dataclasses.asdict(r) for r in result.preflight], **result.counts,
        "mission_s": cfg.mission.duration, "resources": result.resources,
    }
    if result.data is None or not len(result.data.t_ns):
        (out / "summary.json").write_text(json.dumps(extra, indent=2) + "\n")
        return extra
    return write_report(out, result.data, cfg.planner.params.r_a, extra)


def spawned_dry_run(n: int, out: Path, **kwargs: Any) -> dict[str, Any]:
    """dry_run in a fresh spawned process: djitellopy keeps UDP 8889/8890 bound for its process's life, so a
    caller that runs several dry runs (tests) must not hold them itself."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(dry_run, n, out, **kwargs).result()
