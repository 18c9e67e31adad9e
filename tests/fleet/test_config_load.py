"""Lab config: the example loads with the documented defaults; every bad input names file, key and reason."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from datetime import UTC, datetime

import numpy as np
import pytest
from PIL import Image

from fleet.cli import main
from fleet.hub.calibrate import update_calibration_text
from fleet.hub.config import (
    ArenaConfig,
    ConfigError,
    FailsafeConfig,
    MocapConfig,
    PlannerConfig,
    ZenohConfig,
    dryrun_config,
    example_text,
    load,
    loads,
)
from fleet.node.rc import RcGains
from planner.params import preset

SIM = example_text(4, sim=True)


def test_example_loads_with_the_dataclass_defaults():
    cfg = dryrun_config(10)
    assert cfg.names == tuple(f"tello{k}" for k in range(1, 11))
    assert [d.address for d in cfg.drones[:3]] == ["127.0.0.2:12001", "127.0.0.3:12002", "127.0.0.4:12003"]
    assert [d.start for d in cfg.drones] == [(0.0, 0.5 * k) for k in range(10)]
    assert [d.body for d in cfg.drones[:2]] == ["tello1", "tello2"]
    assert cfg.failsafe == FailsafeConfig() and cfg.zenoh == ZenohConfig() and cfg.rc == RcGains()
    assert cfg.mocap == MocapConfig() and cfg.mocap.group is None
    assert cfg.planner == PlannerConfig() and cfg.planner.params == preset("real-cal")
    assert cfg.arena == ArenaConfig(x=(-1.0, 4.0), y=(-1.0, 5.5))
    fence = cfg.arena.geofence
    assert fence.lo[:2] == pytest.approx((-0.7, -0.7)) and fence.hi == pytest.approx((3.7, 5.2, 2.5))
    assert fence.contains([[0, 0, 1.0], [3.8, 0, 1.0], [0, 0, 2.6]]).tolist() == [True, False, False]
    real = load_text(example_text(10))
    assert [d.address for d in real.drones[:2]] == ["192.168.1.101:8889", "192.168.1.102:8889"]
    assert real.mocap.server == "192.168.1.2" and real.mocap.interface == "192.168.1.3"


def test_example_documents_every_key():
    doc = tomllib.loads(SIM)
    for section, cls in [
        ("mocap", MocapConfig),
        ("zenoh", ZenohConfig),
        ("arena", ArenaConfig),
        ("planner", PlannerConfig),
        ("rc", RcGains),
        ("failsafe", FailsafeConfig),
    ]:
        assert set(doc[section]) == {f.name for f in dataclasses.fields(cls)}, section


def test_more_drones_widen_the_room_and_the_sim_ports_follow_the_base():
    cfg = dryrun_config(20, spacing=0.4, base_port=13000)
    assert cfg.drones[-1].start == pytest.approx((0.0, 7.6)) and cfg.arena.y == (-1.0, 8.6)
    assert cfg.drones[-1].address == "127.0.0.21:13019"


def load_text(text: str):
    return loads(text, "lab.toml")


def error_of(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_text(text)
    return str(info.value)


FORM_S = 'kind = "form"\ntext = "S"\nsize = 2.4\ncentre = [1.8, 2.25]\nheading_deg = 0.0\nhold_s = 25.0\n'
BAD = [
    ('address = "127.0.0.4:12003"', 'address = "300.1.1.1"', "drones[2].address: '300.1.1.1' is not an IPv4 address"),
    ('address = "127.0.0.4:12003"', 'address = "127.0.0.4:70000"', "drones[2].address: port 70000 is not within"),
    ('address = "127.0.0.4:12003"', 'address = "127.0.0.4:x"', "drones[2].address: port 'x' is not a number"),
    (
        'address = "127.0.0.4:12003"',
        'address = "127.0.0.3:12009"',
        "drones[2].address: host '127.0.0.3' is also drones[1]'s",
    ),
    ('name = "tello2"', 'name = "tello1"', "drones[1].name: name 'tello1' is also drones[0]'s"),
    ('name = "tello2"', 'name = "tello/2"', "drones[1].name: 'tello/2' must be letters"),
    ('body = "tello3"', 'body = "tello1"', "drones[2].body: body 'tello1' is also drones[0]'s"),
    ('body = "tello3"', "body = 1.5", "drones[2].body: must be a string or an integer, got a number (1.5)"),
    (
        "start = [0.0, 1.5]",
        "start = [0.0, 5.3]",
        "drones[3].start: [0.0, 5.3] is outside the geofence x -0.7..3.7, y -0.7..5.2",
    ),
    ("start = [0.0, 1.5]", "start = [0.0]", "drones[3].start: must be an array of 2, got 1"),
    (
        'name = "tello2"\n',
        'name = "tello2"\ncolour = "red"\n',
        "drones[1].colour: unknown key; known: name, address, body, start",
    ),
    ("version = 1", "version = 2", "version: this tello-fleet reads version 1, got 2"),
    ("[mocap]", "[mocapp]\n[mocap]", "mocapp: unknown key; known: version, drones, mocap"),
    ('up_axis = "y"', 'up_axis = "x"', "mocap.up_axis: must be 'y' or 'z', got 'x'"),
    (
        'up_axis = "y"',
        'up_axis = "y"\nserverr = "1.2.3.4"',
        "mocap.serverr: unknown key; known: kind, server, interface",
    ),
    ('kind = "natnet"', 'kind = "vicon"', "mocap.kind: must be one of 'natnet', 'libmotioncapture', got 'vicon'"),
    ("options = {}", "options = { port = 22222 }", "mocap.options.port: must be a string, got an integer (22222)"),
    (
        'multicast_group = "239.255.42.99"',
        'multicast_group = "10.0.0.1"',
        "mocap.multicast_group: '10.0.0.1' is not a multicast",
    ),
    ('transport = "unicast"', 'transport = "broadcast"', "mocap.transport: must be 'unicast' or 'multicast'"),
    ("data_port = 1511", "data_port = 0", "mocap.data_port: port 0 is not within 1..65535"),
    (
        'endpoint = "tls/127.0.0.1:7447"',
        'endpoint = "127.0.0.1:7447"',
        "zenoh.endpoint: zenoh endpoint '127.0.0.1:7447' must look like",
    ),
    (
        'endpoint = "tls/127.0.0.1:7447"',
        'endpoint = "tcp/127.0.0.1:7447"',
        "zenoh.endpoint: must be a tls/ endpoint (every zenoh link is mutual TLS)",
    ),
    ('cert_dir = "certs"', 'cert_dir = ""', "zenoh.cert_dir: must name the certificate directory"),
    ('cert_dir = "certs"', "cert_dir = 7", "zenoh.cert_dir: must be a string, got an integer (7)"),
    ("lease_ms = 1000", "lease_ms = 5000", "zenoh.lease_ms: must be within 1..1000, got 5000"),
    ("flight_height = 1.0", "flight_height = 3.0", "arena.flight_height: 3.0 m is not below the ceiling (2.5 m)"),
    ("x = [-1.0, 4.0]", "x = [4.0, -1.0]", "arena.x: must be (min, max) with min < max"),
    ("geofence_margin = 0.3", "geofence_margin = 3.0", "arena.geofence_margin: must be within [0, 2.5) m"),
    ("rate_hz = 20.0", 'rate_hz = "fast"', "planner.rate_hz: must be a number, got a string ('fast')"),
    ("rate_hz = 20.0", "rate_hz = -5.0", "planner.rate_hz: must be positive, got -5.0"),
    ("rate_hz = 20.0", "rate_hz = inf", "planner.rate_hz: must be finite, got inf"),
    ('preset = "real-cal"', 'preset = "fast"', "planner.preset: unknown GRF preset 'fast'; known: sim1, sim2, real"),
    ("# v_max = 0.3", "k_zz = 1.0", "planner.overrides.k_zz: unknown GRF parameter 'k_zz'; known:"),
    ("# v_max = 0.3", "delta_u = 5.0", "planner.overrides.delta_u: GRF parameter 'delta_u' must not exceed u_max"),
    ("# v_max = 0.3", "k_neighbours = 5", "planner.overrides.k_neighbours: set k_neighbours in [planner] itself"),
    ("k_neighbours = 3", "k_neighbours = -1", "planner.k_neighbours: must be within 0..16, got -1"),
    ("k_neighbours = 3", "k_neighbours = 99999999999", "planner.k_neighbours: must be within 0..16, got 99999999999"),
    ("k_neighbours = 3", "k_neighbours = 0", "planner.k_neighbours: is 0: none of the 4 drones would avoid another"),
    (
        "rate_hz = 20.0",
        "rate_hz = 1.5",
        "planner.rate_hz: 1.5 Hz plans every 0.667 s: fewer than two plans within failsafe.planner_timeout_s (0.5 s)",
    ),
    ("rate_hz = 20.0", "rate_hz = 1e308", "planner.rate_hz: must be at most 60 Hz"),
    ("ceiling = 2.5", "ceiling = 1e308", "arena.ceiling: must be at most 10 m (the geofence's top), got 1e+308"),
    ("x = [-1.0, 4.0]", "x = [-1.0, 1e308]", "arena.x: spans 1e+308 m, more than a room's 100 m"),
    (
        FORM_S,
        FORM_S.replace("centre = [1.8, 2.25]", "centre = [3.0, 2.25]"),
        "mission.steps[1].centre: the shape (size 2.4 m) centred at [3.0, 2.25] spans x 2.133..3.789, y 1.079..3.455: "
        "outside",
    ),
    (FORM_S, FORM_S.replace("size = 2.4", "size = 1e308"), "mission.steps[1].centre: the shape (size 1e+308 m)"),
    (
        FORM_S,
        FORM_S.replace("size = 2.4", "size = 2.4\ncell_size = 1e-6"),
        "mission.steps[1].cell_size: shape text 'S': 2400000 cells across 2.4 m (cell_size 1e-06), more than 2000",
    ),
    (
        FORM_S,
        FORM_S.replace("size = 2.4", "size = 2.4\ncell_size = 0.006"),
        "mission.steps[1].cell_size: mean shift r_sen = 0.5 m spans 167 cells of 0.006 m: too large a stencil",
    ),
    (
        FORM_S,
        FORM_S + 'trajectory = { kind = "route", waypoints = [[1.8, 2.25], [3.2, 2.25]], speed = 0.2 }',
        "mission.steps[1].trajectory: the shape (size 2.4 m) centred at [3.2, 2.25] spans x",
    ),
    ("k_v = 100.0", "k_v = -1.0", "rc.k_v: RcGains.k_v must be finite and ≥ 0, got -1.0"),
    ("rc_max = 100", "rc_max = true", "rc.rc_max: must be an integer, got a boolean (True)"),
    (
        "battery_critical = 15.0",
        "battery_critical = 50.0",
        "failsafe.battery_critical: need 0 ≤ battery_critical (50.0) <",
    ),
    (
        "mocap_land_after_s = 3.0",
        "mocap_land_after_s = 0.1",
        "failsafe.mocap_land_after_s: must be at least mocap_stale_s",
    ),
    ("link_timeout_s = 1.5", "link_timeout_s = 0", "failsafe.link_timeout_s: must be positive, got 0.0"),
    (
        "mocap_rate_band_hz = [80.0, 140.0]",
        "mocap_rate_band_hz = [140.0, 80.0]",
        "failsafe.mocap_rate_band_hz: must be (low, high)",
    ),
    ('kind = "takeoff"', 'kind = "takeoff"\nheight = 2.5', "mission.steps[0].height: 2.5 m is not below the ceiling"),
    (
        'kind = "takeoff"',
        'kind = "jump"',
        "mission.steps[0].kind: must be one of takeoff, form, hold, route, land, got 'jump'",
    ),
    ('kind = "takeoff"', 'kind = "takeoff"\nhold_s = 3.0', "mission.steps[0].hold_s: unknown key; known: kind, height"),
    ('text = "Y"', 'image = "shapes/none.png"', "mission.steps[2].image: image file '"),
    ('text = "Y"', 'text = "Y"\nimage = "a.png"', "mission.steps[2]: a form step needs exactly one of text or image"),
    (
        'text = "Y"\nsize = 2.4',
        'text = "Y"\nsize = -2.4',
        "mission.steps[2].size: shape text 'Y': size must be a positive",
    ),
    (
        FORM_S,
        FORM_S.replace("hold_s = 25.0", "hold_s = -1.0"),
        "mission.steps[1].hold_s: must be zero or more seconds, got -1.0",
    ),
    (
        FORM_S,
        FORM_S.replace("[1.8, 2.25]", "[9.0, 2.25]"),
        "mission.steps[1].centre: [9.0, 2.25] is outside the geofence",
    ),
    (
        FORM_S,
        FORM_S + 'trajectory = { kind = "scurve", end = [3.0, 2.25], speed = 0.1 }',
        "mission.steps[1].trajectory.amplitude: is required",
    ),
    (
        FORM_S,
        FORM_S + 'trajectory = { kind = "scurve", end = [3.0, 2.25], speed = 0.1, amplitude = 3.5 }',
        "mission.steps[1].trajectory: [",
    ),
    (
        FORM_S,
        FORM_S + 'trajectory = { kind = "route", waypoints = [[3.0, 2.0]], speed = 0.0 }',
        "mission.steps[1].trajectory.speed: route speed must be a positive number of m/s, got 0.0",
    ),
    (
        FORM_S,
        FORM_S + 'trajectory = { kind = "spin" }',
        "mission.steps[1].trajectory.kind: must be one of static, route, scurve",
    ),
    (
        FORM_S,
        FORM_S + "obstacles = { circles = [[1.0, 1.0, -0.2]] }",
        "mission.steps[1].obstacles.circles: obstacle circle radius must be positive",
    ),
    (
        FORM_S,
        FORM_S + "obstacles = { cones = [] }",
        "mission.steps[1].obstacles.cones: unknown key; known: circles, polygons, walls",
    ),
    (
        '# kind = "route"\n# waypoints = [[0.5, 2.25], [3.0, 2.25]]\n# speed = 0.2',
        '[[mission.steps]]\nkind = "route"\nwaypoints = [[0.5, 2.25], [4.0, 2.25]]\nspeed = 0.2',
        "mission.steps[5].waypoints: [4.0, 2.25] is outside the geofence",
    ),
    (
        '# kind = "route"\n# waypoints = [[0.5, 2.25], [3.0, 2.25]]\n# speed = 0.2',
        '[[mission.steps]]\nkind = "hold"\nseconds = 0.0',
        "mission.steps[5].seconds: must be a positive number of seconds",
    ),
    ('[[mission.steps]]\nkind = "land"', "", "mission.steps: a mission starts with takeoff and ends with land"),
    (
        '# kind = "route"\n# waypoints = [[0.5, 2.25], [3.0, 2.25]]\n# speed = 0.2',
        '[[mission.steps]]\nkind = "land"',
        "mission.steps: mission step 5 (land): takeoff and land only come first and last",
    ),
    (
        "version = 1",
        "version = 1\n[calibration.tello9]\ngain_xy = 1.0",
        "calibration.tello9: no drone named 'tello9'; drones: tello1, tello2, tello3, tello4",
    ),
    ("version = 1", "version = [1", "lab.toml: not valid TOML: "),
    # the schema's own messages (pydantic errors, explained)
    ('address = "127.0.0.4:12003"', 'address = "[::1]:12003"', "drones[2].address: '::1' is not an IPv4 address"),
    ('address = "127.0.0.4:12003"', "address = 12003", "drones[2].address: must be a string, got an integer (12003)"),
    ("start = [0.0, 1.5]", 'start = "front"', "drones[3].start: must be an array, got a string ('front')"),
    ("start = [0.0, 1.5]", "start = [0.0, 1.5, 2.0]", "drones[3].start: must be an array of 2, got 3"),
    ("rate_hz = 20.0", "rate_hz = nan", "planner.rate_hz: must be finite, got nan"),
    ("lease_ms = 1000", "lease_ms = 1000.0", "zenoh.lease_ms: must be an integer, got a number (1000.0)"),
    (FORM_S, FORM_S + "obstacles = 3", "mission.steps[1].obstacles: must be a table, got an integer (3)"),
    (
        'kind = "takeoff"',
        "height = 1.0",
        "mission.steps[0].kind: is required (one of takeoff, form, hold, route, land)",
    ),
    (
        FORM_S,
        FORM_S + 'trajectory = { kind = "route", waypoints = [[3.0, 2.0]] }',
        "mission.steps[1].trajectory.speed: is required",
    ),
    (
        FORM_S,
        FORM_S + "obstacles = { circles = [[1.0, 1.0]] }",
        "mission.steps[1].obstacles.circles[0]: must be an array of 3, got 2",
    ),
    (
        "version = 1",
        "version = 1\n[calibration.tello2]\ndelay_z = -0.1",
        "calibration.tello2.delay_z: must be within [0, 1] s, got -0.1",
    ),
    (  # a dead time or lag no Tello has: a unit or a digit wrong (tello.response)
        "version = 1",
        "version = 1\n[calibration.tello2]\ndelay_xy = 30.0",
        "calibration.tello2.delay_xy: must be within [0, 1] s, got 30.0",
    ),
    (
        "version = 1",
        "version = 1\n[calibration.tello3]\ntau_xy = -0.8",
        "calibration.tello3.tau_xy: must be within (0, 3] s",
    ),
    (
        "version = 1",
        "version = 1\n[calibration.tello3]\ntau_z = 8.0",
        "calibration.tello3.tau_z: must be within (0, 3] s",
    ),
    (
        "version = 1",
        "version = 1\n[calibration.tello2]\ncalibrated_at = 5",
        "calibration.tello2.calibrated_at: must be a date-time, a date or a string, got an integer (5)",
    ),
]


@pytest.mark.parametrize("old, new, message", BAD, ids=[m.split(":")[0] for _, _, m in BAD])
def test_bad_config_names_file_key_and_reason(old, new, message):
    assert old in SIM, old
    text = SIM.replace(old, new, 1)
    assert error_of(text).startswith(message if message.startswith("lab.toml") else f"lab.toml: {message}")


def test_required_sections_and_keys():
    assert error_of("version = 1\n") == "lab.toml: drones: is required"
    no_arena = SIM[: SIM.index("[arena]")] + SIM[SIM.index("# ---- planner") :]
    assert error_of(no_arena) == "lab.toml: arena: is required"
    assert error_of(SIM.replace('address = "127.0.0.2:12001"\n', "")) == "lab.toml: drones[0].address: is required"
    assert error_of(SIM.replace("x = [-1.0, 4.0]", "")) == "lab.toml: arena.x: is required"
    assert (
        error_of("drones = []\n" + SIM[SIM.index("# ---- motion") :])
        == "lab.toml: drones: name at least one drone ([[drones]] tables)"
    )
    assert error_of("drones = 3\n") == "lab.toml: drones: must be an array, got an integer (3)"


def test_cert_dir_is_relative_to_the_config_file(tmp_path):
    (tmp_path / "lab.toml").write_text(SIM.replace('cert_dir = "certs"', 'cert_dir = "keys/lab"'))
    assert load(tmp_path / "lab.toml").zenoh.cert_dir == str(tmp_path / "keys" / "lab")
    (tmp_path / "afile").write_text("")
    with pytest.raises(ConfigError, match="zenoh.cert_dir: .*afile is not a directory"):
        loads(SIM.replace('cert_dir = "certs"', 'cert_dir = "afile"'), "lab.toml", tmp_path)


def test_optional_sections_default(tmp_path):
    start = SIM.index("# ---- motion capture")
    end = SIM.index("# ---- arena")
    cfg = load_text(SIM[:start] + SIM[end:])
    assert cfg.mocap == MocapConfig() and cfg.zenoh == ZenohConfig()


def test_shape_image_is_resolved_relative_to_the_config_file(tmp_path, monkeypatch):
    (tmp_path / "lab" / "shapes").mkdir(parents=True)
    img = np.full((40, 40), 255, np.uint8)
    img[5:35, 10:30] = 0  # a dark 30 × 20 block
    Image.fromarray(img).save(tmp_path / "lab" / "shapes" / "block.png")
    path = tmp_path / "lab" / "lab.toml"
    path.write_text(SIM.replace('text = "Y"', 'image = "shapes/block.png"'))
    monkeypatch.chdir(tmp_path)
    cfg = load(path)
    shape = cfg.mission.steps[2].shape.shape
    assert shape.size == pytest.approx(2.4) and shape.mask.shape == (100, 67)  # 30:20 block, 100 cells tall
    missing = tmp_path / "lab" / "other.toml"
    missing.write_text(SIM.replace('text = "Y"', 'image = "shapes/none.png"'))
    expected = (
        f"{missing}: mission.steps[2].image: image file '{tmp_path / 'lab' / 'shapes' / 'none.png'}' does not exist"
    )
    with pytest.raises(ConfigError, match="does not exist") as info:
        load(missing)
    assert str(info.value) == expected and info.value.key == "mission.steps[2].image"
    with pytest.raises(ConfigError, match="cannot read the lab config"):
        load(tmp_path / "absent.toml")


def test_calibration_tables_set_the_rc_gain():
    when = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    text = update_calibration_text(
        SIM, "tello2", {"gain_xy": 0.8, "tau_xy": 0.3, "delay_xy": 0.05, "calibrated_at": when}
    )
    cfg = load_text(text)
    assert cfg.drone("tello2").rc.k_v == pytest.approx(125.0)
    assert cfg.drone("tello2").rc.k_z == 150.0 and cfg.drone("tello1").rc.k_v == 100.0
    assert cfg.drone("tello2").calibration == {"gain_xy": 0.8, "tau_xy": 0.3, "delay_xy": 0.05}
    bad = update_calibration_text(SIM, "tello2", {"gain_xy": -0.8})
    assert error_of(bad) == "lab.toml: calibration.tello2.gain_xy: must be positive, got -0.8"
    bad = update_calibration_text(SIM, "tello2", {"gain_q": 1.0})
    assert error_of(bad).startswith("lab.toml: calibration.tello2.gain_q: unknown key; known: gain_xy, tau_xy")
    with pytest.raises(Exception, match="no drone named 'ghost'"):
        cfg.drone("ghost")


def test_init_writes_an_example_that_loads(tmp_path, capsys):
    path = tmp_path / "lab.toml"
    assert main(["init", str(path), "--drones", "3", "--sim"]) == 0
    assert f"wrote {path}: 3 drones, mission of 6 steps (100 s in the air)" in capsys.readouterr().out
    cfg = load(path)
    assert cfg.names == ("tello1", "tello2", "tello3") and cfg.drones[2].address == "127.0.0.4:12003"
    assert main(["init", str(path)]) == 2
    assert f"{path} exists; use --force" in capsys.readouterr().err
    assert main(["init", str(path), "--force"]) == 0
    cfg = load(path)
    assert len(cfg.drones) == 10 and cfg.drones[9].host == "192.168.1.110" and cfg.drones[9].port == 8889
    assert math.isclose(cfg.mission.duration, 100.0)


def test_a_mocap_backend_the_installed_package_lacks_is_refused_naming_it():
    text = SIM.replace('kind = "natnet"', 'kind = "libmotioncapture"', 1).replace(
        'system = "optitrack"', 'system = "nokov"'
    )
    assert error_of(text) == (
        "lab.toml: mocap.system: 'nokov' is not a backend of the installed motioncapture 1.1 "
        "(it has: mock, optitrack, qualisys, vicon, vrpn)"
    )
    ok = loads(SIM.replace('kind = "natnet"', 'kind = "libmotioncapture"', 1), "lab.toml")
    assert (ok.mocap.kind, ok.mocap.system) == ("libmotioncapture", "optitrack")
