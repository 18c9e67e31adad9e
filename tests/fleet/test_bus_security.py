"""The bus lets in only the fleet: real zenoh sessions against a real hub (mutual TLS, access control by the
client certificate's common name), and the one-line errors for certificates that are not the right ones."""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import subprocess
import sys
import time

import pytest
import zenoh

from fleet.wire import bus, certs
from fleet.wire.messages import DroneMode
from fleet.wire.modes import Mode
from planner.errors import InputError

pytestmark = pytest.mark.timeout(120)
SETTLE_S = 0.4


def _raw_client(endpoint: str, tls: dict | None, timeout_ms: int = 1000) -> zenoh.Config:
    """A client config written by hand, as an outsider would (no fleet.wire.bus checks)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/timeout_ms", str(timeout_ms))
    if tls is not None:
        c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


class Hub:
    """The hub with a subscriber on fleet/** and a liveliness watcher on fleet/alive/*: what reaches it."""

    def __init__(self, directory) -> None:
        self.endpoint = bus.free_endpoint()
        self.session = bus.open_hub(self.endpoint, certs_dir=directory, drones=["tello1", "tello2"])
        self.puts: list[str] = []
        self.tokens: list[str] = []
        self._sub = self.session.declare_subscriber("fleet/**", self._on_put, allowed_origin=zenoh.Locality.REMOTE)
        self._alive = self.session.liveliness().declare_subscriber(
            "fleet/alive/*",
            lambda s: self.tokens.append(str(s.key_expr)) if s.kind == zenoh.SampleKind.PUT else None,
            history=True,
        )

    def _on_put(self, sample: zenoh.Sample) -> None:
        self.puts.append(str(sample.key_expr))

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def hub(lab_certs):
    h = Hub(lab_certs)
    yield h
    h.close()


def test_a_client_without_a_certificate_cannot_connect(hub, lab_certs):
    with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
        zenoh.open(_raw_client(hub.endpoint.replace("tls/", "tcp/"), None))
    with pytest.raises(zenoh.ZError):  # TLS, trusting the lab CA, but presenting no certificate
        zenoh.open(_raw_client(hub.endpoint, {"root_ca_certificate": str(lab_certs / "ca.pem")}))
    with pytest.raises(InputError, match="no zenoh hub answered"):  # fleet.wire.bus with no certificates at all
        os.environ.pop(bus.CERTS_ENV)
        try:
            bus.open_client(hub.endpoint.replace("tls/", "tcp/"), timeout_s=0.3)
        finally:
            os.environ[bus.CERTS_ENV] = str(lab_certs)
    assert hub.puts == [] and hub.tokens == []


def test_a_certificate_of_another_ca_cannot_connect(hub, tmp_path):
    certs.create(tmp_path / "rogue", ["tello1"])  # the same names, a CA of its own
    with pytest.raises(InputError, match="no zenoh hub answered"):
        bus.open_client(hub.endpoint, certs_dir=tmp_path / "rogue", identity="manager", timeout_s=0.5)


def test_an_expired_certificate_is_refused_by_name_and_by_the_hub(hub, lab_certs, tmp_path):
    d = tmp_path / "c"
    shutil.copytree(lab_certs, d)
    old = dt.datetime.now(dt.UTC) - dt.timedelta(days=30)
    certs.issue(d, "planner-tello1", days=1, not_before=old)
    with pytest.raises(InputError) as err:
        bus.open_client(hub.endpoint, certs_dir=d, identity="planner-tello1")
    assert str(err.value).startswith(f"{d / 'planner-tello1.pem'}: certificate expired on ") and "\n" not in str(
        err.value
    )
    ident = {
        "root_ca_certificate": str(d / "ca.pem"),
        "connect_certificate": str(d / "planner-tello1.pem"),
        "connect_private_key": str(d / "planner-tello1.key"),
    }
    with pytest.raises(zenoh.ZError):  # bypassing the check: the hub's TLS refuses it too
        zenoh.open(_raw_client(hub.endpoint, ident))


def test_wrong_role_unknown_and_unprotected_certificates_are_one_line_errors(lab_certs, tmp_path):
    d = tmp_path / "c"
    shutil.copytree(lab_certs, d)
    shutil.copy(d / "planner-tello1.pem", d / "planner-tello2.pem")  # tello1's certificate passed off as tello2's
    shutil.copy(d / "planner-tello1.key", d / "planner-tello2.key")
    shutil.copy(d / "observer.pem", d / "manager.pem")
    shutil.copy(d / "observer.key", d / "manager.key")
    cases = {
        "planner-tello2": f"{d / 'planner-tello2.pem'}: issued to common name planner-tello1, not 'planner-tello2'",
        "manager": f"{d / 'manager.pem'}: issued to common name observer, not 'manager'",
        "planner-ghost": f"{d / 'planner-ghost.pem'}: no such certificate file for bus identity 'planner-ghost'",
    }
    for name, text in cases.items():
        with pytest.raises(InputError) as err:
            certs.identity(d, name)
        assert str(err.value).startswith(text) and "\n" not in str(err.value), str(err.value)
    os.chmod(d / "observer.key", 0o644)
    with pytest.raises(InputError, match=r"observer.key: private key is readable by others \(mode 0644\)"):
        certs.identity(d, "observer")
    with pytest.raises(InputError, match="bus identity 'root'"):
        certs.identity(d, "root")
    # the planner process says it in one line and exits 2
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fleet.cli",
            "planner",
            "--drone",
            "tello2",
            "--certs",
            str(d),
            "--hub",
            "tls/127.0.0.1:9",
            "--hub-id",
            "00" * 8,
            "--address",
            "127.0.0.1:9",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "planner-tello2.pem: issued to common name planner-tello1" in proc.stderr


def test_new_certificates_are_private_and_rotation_keeps_the_ca(tmp_path):
    d = tmp_path / "lab"
    certs.create(d, ["tello1"])
    assert {p.name: oct(p.stat().st_mode & 0o777) for p in d.glob("*.key")} == {
        n: "0o600" for n in ("ca.key", "manager.key", "observer.key", "planner-tello1.key")
    }
    assert oct(d.stat().st_mode & 0o777) == "0o700"
    ca, first = (d / "ca.pem").read_bytes(), (d / "manager.pem").read_bytes()
    certs.create(d, ["tello1", "tello2"])
    assert (d / "ca.pem").read_bytes() == ca and (d / "manager.pem").read_bytes() != first
    assert certs.identity(d, "planner-tello2").name == "planner-tello2"


def _send_everything(session: zenoh.Session, keys: list[str]) -> list:
    tokens = []
    for key in keys:
        session.put(key, b"forged")
        pub = session.declare_publisher(key)
        pub.put(b"forged")
        pub.undeclare()
    for name in ("tello1", "tello2", "ghost"):
        tokens.append(session.liveliness().declare_token(bus.key_alive(name)))
    return tokens


FORGED = [
    bus.KEY_SWARM,
    bus.key_turn("tello1"),
    bus.key_turn("tello2"),
    bus.key_mode("tello1"),
    bus.key_mode("tello2"),
    bus.KEY_MISSION,
    bus.KEY_SHAPE,
    bus.KEY_ROUTE,
    bus.KEY_OBSTACLES,
    bus.KEY_HEALTH_MOCAP,
    bus.key_state("tello1"),
    bus.key_diag("tello2"),
]


def test_the_observer_receives_but_cannot_publish_anything(hub):
    obs = bus.open_client(hub.endpoint, identity="observer")
    try:
        got = []
        obs.declare_subscriber("fleet/**", lambda s: got.append(str(s.key_expr)), allowed_origin=zenoh.Locality.REMOTE)
        time.sleep(SETTLE_S)
        tokens = _send_everything(obs, [*FORGED, bus.key_diag("tello1")])
        hub.session.put(bus.KEY_SWARM, b"real")
        hub.session.put(bus.key_mode("tello1"), b"real")
        time.sleep(SETTLE_S)
        assert hub.puts == [] and hub.tokens == []
        assert sorted(got) == sorted([bus.KEY_SWARM, bus.key_mode("tello1")])  # it does read the fleet
        del tokens
    finally:
        obs.close()


def test_a_planner_certificate_publishes_only_its_own_drone(hub):
    p1 = bus.open_client(hub.endpoint, identity="planner-tello1")
    try:
        got, wide = [], []
        wanted = (
            bus.key_turn("tello1"),
            bus.key_mode("tello1"),
            bus.KEY_MISSION,
            bus.key_turn("tello2"),
            bus.key_mode("tello2"),
            bus.KEY_SWARM,
            bus.key_state("tello2"),
            bus.key_diag("tello2"),
        )
        for key in wanted:  # its own inputs, and others' keys one by one
            p1.declare_subscriber(key, lambda s: got.append(str(s.key_expr)), allowed_origin=zenoh.Locality.REMOTE)
        p1.declare_subscriber("fleet/**", lambda s: wide.append(1), allowed_origin=zenoh.Locality.REMOTE)
        time.sleep(SETTLE_S)
        tokens = _send_everything(p1, FORGED)
        p1.put(bus.key_diag("tello1"), b"own")
        p1.liveliness().declare_token(bus.key_alive("tello1"))
        tok = p1.liveliness().declare_token(bus.key_alive("tello1"))
        time.sleep(SETTLE_S)
        assert hub.puts == [bus.key_diag("tello1")]  # tello2's diag, the swarm, turns, modes: none arrived
        assert hub.tokens == [bus.key_alive("tello1")]  # tello2's and ghost's tokens never appeared
        # what the hub sends reaches it only on its own inputs
        for key in wanted:
            hub.session.put(key, DroneMode(1, Mode.LANDED, 1, 1).encode())
        time.sleep(SETTLE_S)
        assert sorted(got) == sorted([bus.key_turn("tello1"), bus.key_mode("tello1"), bus.KEY_MISSION])
        assert len(wide) == 3  # a wildcard subscription gets no more than its own inputs either
        del tokens, tok
    finally:
        p1.close()


def test_a_ca_certificate_with_an_unknown_name_gets_nothing(hub, lab_certs, tmp_path):
    d = tmp_path / "c"
    shutil.copytree(lab_certs, d)
    certs.issue(d, "planner-ghost")  # issued by the lab CA, but no drone of this hub
    ghost = bus.open_client(hub.endpoint, certs_dir=d, identity="planner-ghost")
    try:
        got = []
        ghost.declare_subscriber("fleet/**", lambda s: got.append(1), allowed_origin=zenoh.Locality.REMOTE)
        time.sleep(SETTLE_S)
        tokens = _send_everything(ghost, [*FORGED, "fleet/diag/ghost"])
        hub.session.put(bus.KEY_SWARM, b"real")
        time.sleep(SETTLE_S)
        assert hub.puts == [] and hub.tokens == [] and got == []
        del tokens
    finally:
        ghost.close()


def test_init_and_certs_commands_make_the_lab_certificates(tmp_path):
    from fleet.hub.config import load

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    run = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "init", "--drones", "2", str(tmp_path / "lab.toml")],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    cfg = load(tmp_path / "lab.toml")
    assert cfg.zenoh.endpoint.startswith("tls/") and cfg.zenoh.cert_dir == str(tmp_path / "certs")
    for name in ("manager", "observer", "planner-tello1", "planner-tello2"):
        assert certs.identity(cfg.zenoh.cert_dir, name).name == name
    assert bus.drones_with_certs(cfg.zenoh.cert_dir) == ["tello1", "tello2"]
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "fleet.cli",
            "certs",
            str(tmp_path / "certs"),
            "--config",
            str(tmp_path / "lab.toml"),
            "--drone",
            "tello9",
            "--host",
            "10.1.2.3",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert run.returncode == 0 and "wrote 5 certificates" in run.stdout, run.stderr
    from cryptography import x509

    san = (
        x509.load_pem_x509_certificate((tmp_path / "certs" / "manager.pem").read_bytes())
        .extensions.get_extension_for_class(x509.SubjectAlternativeName)
        .value
    )
    assert {str(ip) for ip in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.1.2.3"}


def test_access_control_names_every_role():
    acl = bus.access_control(["tello1", "tello2"])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {
        "manager": ["manager"],
        "observer": ["observer"],
        "planner-tello1": ["planner-tello1"],
        "planner-tello2": ["planner-tello2"],
    }
    rules = {r["id"]: r for r in acl["rules"]}
    ingress_puts = {r["id"]: r["key_exprs"] for r in acl["rules"] if "put" in r["messages"] and "ingress" in r["flows"]}
    assert ingress_puts == {
        "manager": ["fleet/**"],
        "planner-tello1-diag": ["fleet/diag/tello1"],
        "planner-tello2-diag": ["fleet/diag/tello2"],
    }
    assert rules["planner-tello1-alive"]["key_exprs"] == ["fleet/alive/tello1"]
    assert all(r["permission"] == "allow" for r in acl["rules"])
    zenoh.Config.from_json5(json.dumps({"access_control": acl}))  # zenoh accepts it
