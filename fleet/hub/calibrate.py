"""rc → velocity calibration by step tests under mocap, and writing the result into the lab config (TOML).

Model per channel (what `sim_backend.tello_model` simulates): the velocity along the channel's axis follows
v̇ = (K·rc/100 − v)/τ, the sticks acting a dead time d after they were sent. A step follows centred sticks, so for
s < d after its onset the velocity still decays from its value v0 there, and then rises to v∞ = K·rc/100: the
displacement is x(s) = x0 + v0·τ·(1 − e^{−s/τ}) for s < d, and after it
x0 + v0·τ·(1 − e^{−d/τ}) + v∞·(s − d) + (v_d − v∞)·τ·(1 − e^{−(s−d)/τ}), with v_d = v0·e^{−d/τ}.
Fitting positions (not differentiated velocities) keeps mocap noise out of the estimate. K is the speed at
full stick [m/s, or rad/s for yaw], τ the time constant [s]. Keep the amplitude small enough that the
acceleration limit is not reached (K·A/100/τ below ≈ 1.5 m/s²): a limited rise looks like a longer τ.

Channels and the axis each is measured along (yaw and position at the step's onset):
xy: b forward / back along the body's forward axis, a right / left along its right axis; z: c up / down;
yaw: d clockwise / counter-clockwise as −Δψ (mocap ψ is CCW-positive). Each channel is stepped both ways
so the drone ends near where it started; with the defaults an xy step travels about 1 m.

The result goes into the lab config as a `[calibration.<DRONE>]` table (`write_calibration`): keys
gain_xy, tau_xy, delay_xy, gain_z, … for the axes run, plus calibrated_at; an existing table of that name is
replaced (its sub-tables kept), the rest of the file is kept byte for byte.
"""

from __future__ import annotations

import math
import os
import re
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.optimize import curve_fit

from mocap import axes
from planner.errors import InputError
from tello import response

Array = npt.NDArray[np.float64]
PoseReader = Callable[[], "tuple[Array, float] | None"]  # () -> (position (3,) [m, world], ψ [rad]) or None


@dataclass(frozen=True)
class StepTest:
    """One step: rc channel (0..3 = a b c d) pushed to sign·amplitude."""

    name: str
    channel: int
    sign: int


AXES: dict[str, tuple[StepTest, ...]] = {
    "xy": (StepTest("forward", 1, 1), StepTest("back", 1, -1), StepTest("right", 0, 1), StepTest("left", 0, -1)),
    "z": (StepTest("up", 2, 1), StepTest("down", 2, -1)),
    "yaw": (StepTest("cw", 3, 1), StepTest("ccw", 3, -1)),
}


@dataclass(frozen=True)
class CalibrationPlan:
    """What to step and for how long."""

    axes: tuple[str, ...] = ("xy", "z", "yaw")
    amplitude: int = 40  # rc units of each step
    duration: float = 2.5  # s each step is held (≥ dead time + 3 τ)
    settle: float = 1.5  # s of rc 0 before each step
    sample_hz: float = 100.0  # pose sampling rate
    rc_hz: float = 20.0  # rc repetition rate (a lost datagram must not end a step)

    def __post_init__(self) -> None:
        unknown = [a for a in self.axes if a not in AXES]
        if unknown or not self.axes:
            raise InputError(f"calibration axes must be among {list(AXES)}, got {list(self.axes)}")
        if not 10 <= self.amplitude <= 100:
            raise InputError(f"calibration amplitude must be within 10..100 rc, got {self.amplitude}")
        if not (self.duration > 0.5 and self.settle >= 0 and self.sample_hz >= self.rc_hz > 0):
            raise InputError(
                f"calibration needs duration > 0.5 s, settle ≥ 0, sample_hz ≥ rc_hz > 0; got {self.duration}, "
                f"{self.settle}, {self.sample_hz}, {self.rc_hz}"
            )

    def tests(self) -> tuple[StepTest, ...]:
        return tuple(t for axis in self.axes for t in AXES[axis])


@dataclass(frozen=True)
class StepRecord:
    """Samples of one step: t (K,) s since the onset, x (K,) displacement along the channel's axis [m or rad]."""

    test: StepTest
    rc: int
    t: Array
    x: Array


@dataclass(frozen=True)
class StepFit:
    """Fitted model of one step: gain K at full stick, τ [s], dead time d [s], residual RMS [m or rad]."""

    gain: float
    tau: float
    delay: float
    rmse: float


@dataclass(frozen=True)
class AxisCalibration:
    """An axis' gain, τ and dead time: the means over its steps' fits."""

    axis: str
    gain: float
    tau: float
    delay: float
    fits: tuple[StepFit, ...]


def step_response(s: Array, x0: float, v0: float, v_inf: float, tau: float, delay: float) -> Array:
    """Displacement x(s) of the module docstring's model, s (K,) seconds since the onset."""
    after = np.maximum(s - delay, 0.0)
    before = np.minimum(s, delay)
    v_d = v0 * np.exp(-delay / tau)  # the centred sticks act until the dead time has passed
    x_d = v0 * tau * (1.0 - np.exp(-before / tau))
    return x0 + x_d + v_inf * after + (v_d - v_inf) * tau * (1.0 - np.exp(-after / tau))


def fit_step(t: Array, x: Array, rc: int) -> StepFit:
    """Fit K, τ, d (and the nuisance x0, v0) to one step's displacement samples."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    if t.shape != x.shape or t.ndim != 1 or t.size < 20:
        raise InputError(f"a step fit needs ≥ 20 samples of t and x with equal shapes, got {t.shape}, {x.shape}")
    if rc == 0:
        raise InputError("a step fit needs a non-zero rc amplitude")
    tail = t >= t[-1] - 0.25 * (t[-1] - t[0])
    slope = np.polyfit(t[tail], x[tail], 1)[0] if tail.sum() >= 2 else 0.0
    guess = [x[0], 0.0, slope, 0.3, 0.05]
    lower = [-np.inf, -np.inf, -np.inf, 0.01, 0.0]
    upper = [np.inf, np.inf, np.inf, response.TAU_MAX_S, response.DELAY_MAX_S]
    try:
        popt, _ = curve_fit(step_response, t, x, p0=guess, bounds=(lower, upper), maxfev=5000)
    except RuntimeError as exc:
        raise InputError(f"step fit did not converge: {exc}") from None
    if popt[3] >= 0.99 * upper[3] or popt[4] >= 0.99 * upper[4]:
        raise InputError(
            f"step fit: τ {popt[3]:.2f} s or dead time {popt[4]:.2f} s at the fit's bound (≤ {upper[3]:g}, "
            f"≤ {upper[4]:g} s): the drone did not follow the step, or the step was too short"
        )
    rmse = float(np.sqrt(np.mean((step_response(t, *popt) - x) ** 2)))
    return StepFit(gain=float(popt[2] * 100.0 / rc), tau=float(popt[3]), delay=float(popt[4]), rmse=rmse)


def fit_axes(records: Sequence[StepRecord]) -> dict[str, AxisCalibration]:
    """Per axis, the mean gain, τ and delay over its steps."""
    out = {}
    for axis, tests in AXES.items():
        fits = tuple(fit_step(r.t, r.x, r.rc) for r in records if r.test in tests)
        if fits:
            out[axis] = AxisCalibration(
                axis,
                float(np.mean([f.gain for f in fits])),
                float(np.mean([f.tau for f in fits])),
                float(np.mean([f.delay for f in fits])),
                fits,
            )
    return out


def pose_reader(source: object, body_id: int, clock: Callable[[], float]) -> PoseReader:
    """A `PoseReader` over a mocap `PoseSource` (bodies() / sample(t)): body_id's position and yaw ψ."""

    def read() -> tuple[Array, float] | None:
        ids, positions, quats, tracked = source.sample(clock())  # type: ignore[attr-defined]
        hit = np.flatnonzero(ids == body_id)
        if hit.size == 0 or not tracked[hit[0]]:
            return None
        return positions[hit[0]].copy(), float(axes.yaw(quats[hit[0]]))

    return read


def frame_pose_reader(source: object, body: str | int, max_age_s: float = 0.1) -> PoseReader:
    """A `PoseReader` over a started `mocap.frame_source.FrameSource`'s latest frame (world frame): the body of
    that name (or id); None when it is missing or untracked or the frame is older than max_age_s."""

    def read() -> tuple[Array, float] | None:
        latest = source.latest()  # type: ignore[attr-defined]
        if latest is None or (time.monotonic_ns() - latest[1]) * 1e-9 > max_age_s:
            return None
        for b in latest[0].bodies:
            if (b.name == body if isinstance(body, str) else b.id == body) and b.tracked:
                return np.array(b.position, dtype=float), float(axes.yaw(b.quaternion))
        return None

    return read


def _project(test: StepTest, p0: Array, yaw0: float, p: Array, yaw_unwrapped: float) -> float:
    """Displacement along the test's axis since the onset (yaw: clockwise angle)."""
    d = p - p0
    if test.channel == 1:
        return float(d[0] * math.cos(yaw0) + d[1] * math.sin(yaw0))
    if test.channel == 0:
        return float(d[0] * math.sin(yaw0) - d[1] * math.cos(yaw0))
    if test.channel == 2:
        return float(d[2])
    return -(yaw_unwrapped - yaw0)


def run_step_tests(
    plan: CalibrationPlan,
    send_rc: Callable[[tuple[int, int, int, int]], object],
    read_pose: PoseReader,
    clock: Callable[[], float],
    sleep: Callable[[float], None],
) -> list[StepRecord]:
    """Fly the plan's steps on a hovering drone; returns one record per step. Ends with rc 0.

    send_rc sends sticks a b c d; read_pose gives the drone's latest mocap pose (None if not tracked); clock and
    sleep are the time source (a simulated clock in tests). One fixed schedule runs through all segments: poses
    every 1/sample_hz, rc every 1/rc_hz, segment lengths rounded to whole rc periods, so a step's first rc
    follows the last zero by exactly one rc period (a rate-limited sender never drops it).
    """
    period = 1.0 / plan.sample_hz
    rc_every = max(1, round(plan.sample_hz / plan.rc_hz))

    def samples(seconds: float) -> int:
        return max(1, math.ceil(seconds * plan.sample_hz / rc_every)) * rc_every

    segments: list[tuple[tuple[int, int, int, int], int, StepTest | None]] = []
    for planned in plan.tests():
        step = [0, 0, 0, 0]
        step[planned.channel] = planned.sign * plan.amplitude
        segments.append(((0, 0, 0, 0), samples(plan.settle), None))
        segments.append(((step[0], step[1], step[2], step[3]), samples(plan.duration), planned))

    records = []
    start, k = clock(), 0
    try:
        for sticks, count, test in segments:
            onset, first, ts, xs = clock(), None, [], []
            yaw_acc = yaw_prev = 0.0
            for _ in range(count):
                if k % rc_every == 0:
                    send_rc(sticks)
                if test is not None:
                    pose = read_pose()
                    if pose is not None and first is None:
                        first, yaw_acc, yaw_prev = pose, pose[1], pose[1]
                    if pose is not None and first is not None:
                        yaw_acc += (pose[1] - yaw_prev + math.pi) % (2 * math.pi) - math.pi
                        yaw_prev = pose[1]
                        ts.append(clock() - onset)
                        xs.append(_project(test, first[0], first[1], pose[0], yaw_acc))
                k += 1
                sleep(max(0.0, start + k * period - clock()))
            if test is not None:
                if len(ts) < 20:
                    raise InputError(f"calibration step {test.name!r}: only {len(ts)} tracked poses (need ≥ 20)")
                records.append(StepRecord(test, sticks[test.channel], np.array(ts), np.array(xs)))
    finally:
        send_rc((0, 0, 0, 0))
    return records


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
_HEADER = re.compile(r"^\s*\[")


def calibration_values(axes: Mapping[str, AxisCalibration], when: datetime | None = None) -> dict[str, object]:
    """The keys written to `[calibration.<DRONE>]`: gain_<axis>, tau_<axis>, delay_<axis>, calibrated_at."""
    values: dict[str, object] = {}
    for axis, cal in axes.items():
        values[f"gain_{axis}"] = round(cal.gain, 4)
        values[f"tau_{axis}"] = round(cal.tau, 4)
        values[f"delay_{axis}"] = round(cal.delay, 4)
    values["calibrated_at"] = (when or datetime.now(UTC)).replace(microsecond=0)
    return values


def _toml_value(value: object) -> str:
    if isinstance(value, datetime):
        return value.isoformat()
    if isinstance(value, float) and math.isfinite(value):
        return repr(value)
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    raise InputError(f"calibration value {value!r} cannot be written to TOML")


def update_calibration_text(text: str, drone: str, values: Mapping[str, object], source: str = "config") -> str:
    """`text` with its `[calibration.<drone>]` table replaced by `values` (or appended); the rest unchanged."""
    if not _BARE_KEY.match(drone):
        raise InputError(f"drone name {drone!r} must be a bare TOML key (letters, digits, _ and -)")
    try:
        old_doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source}: not valid TOML: {exc}") from None
    header = re.compile(rf"^\s*\[\s*calibration\s*\.\s*{re.escape(drone)}\s*\]\s*(#.*)?$")
    block = [f"[calibration.{drone}]\n"] + [f"{k} = {_toml_value(v)}\n" for k, v in values.items()]
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if header.match(line)), None)
    if start is None:
        sep = "" if not text else ("\n" if text.endswith("\n") else "\n\n")
        new_text = text + sep + "".join(block)
    else:
        end = next((j for j in range(start + 1, len(lines)) if _HEADER.match(lines[j])), len(lines))
        tail_blank = [] if end == len(lines) else ["\n"]
        new_text = "".join(lines[:start] + block + tail_blank + lines[end:])
    try:
        new_doc = tomllib.loads(new_text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source}: cannot add [calibration.{drone}] safely: {exc}") from None
    expected = dict(old_doc)
    calibration = dict(expected.get("calibration", {}))
    old_table = calibration.get(drone, {})
    calibration[drone] = {**values, **{k: v for k, v in old_table.items() if isinstance(v, dict)}}
    expected["calibration"] = calibration
    if new_doc != expected:
        raise InputError(f"{source}: [calibration.{drone}] is defined in a way this writer cannot replace safely")
    return new_text


def check_writable(path: str | Path, drone: str) -> None:
    """Fail early (before flying) if the table cannot be written: a bad drone name or an invalid TOML file."""
    path = Path(path)
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    update_calibration_text(text, drone, {"gain_xy": 1.0}, source=str(path))


def write_calibration(path: str | Path, drone: str, values: Mapping[str, object]) -> None:
    """Replace (or add) the `[calibration.<drone>]` table in the TOML file at path, atomically."""
    path = Path(path)
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    new_text = update_calibration_text(text, drone, values, source=str(path))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(new_text, encoding="utf-8")
    os.replace(tmp, path)
