"""The lab's certificates: a CA and one certificate per bus role, made and checked with `cryptography`.

Roles and common names (the hub's access control matches on the CN, fleet.wire.bus.access_control):
  manager            CN "manager"          the hub (router); its certificate also names the hub's host(s)
  planner of DRONE   CN "planner-DRONE"    one per drone
  observer           CN "observer"         read-only tools (benchmarks, viewers)
Files in the certificate directory: ca.pem (+ ca.key, the CA's key, for adding or rotating certificates),
and NAME.pem / NAME.key per identity, NAME being its CN. Private keys are written 0600 (the directory 0700).
`identity(dir, name)` checks one identity before zenoh gets it, with a one-line error naming the file: missing,
not issued by this CA, expired or not yet valid, a common name other than the one asked for (a wrong-role
certificate), or a private key that others can read.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from planner.errors import InputError

MANAGER, OBSERVER, PLANNER_PREFIX = "manager", "observer", "planner-"
CA_NAME = "tello-fleet lab CA"
DEFAULT_DAYS = 365
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
_DRONE_RE = re.compile(r"^[A-Za-z0-9_\-.]+$")


def planner_name(drone: str) -> str:
    """The common name of drone `drone`'s planner certificate: planner-<drone>."""
    if not isinstance(drone, str) or not _DRONE_RE.match(drone):
        raise InputError(f"drone name {drone!r} must be letters, digits, '_', '-' or '.'")
    return PLANNER_PREFIX + drone


def check_name(name: str) -> str:
    """`name` if it is an identity of the fleet: 'manager', 'observer' or 'planner-<drone>'."""
    if name in (MANAGER, OBSERVER) or (
        name.startswith(PLANNER_PREFIX) and _DRONE_RE.match(name[len(PLANNER_PREFIX) :])
    ):
        return name
    raise InputError(f"bus identity {name!r} is not 'manager', 'observer' or 'planner-<drone>'")


@dataclass(frozen=True)
class Identity:
    """One checked identity: its common name and the PEM files zenoh's TLS link reads."""

    name: str
    ca: Path
    cert: Path
    key: Path


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write `data` to `path` created with `mode` (a private key is never readable by others, not even briefly)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(tmp, mode)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _issue(
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    name: str,
    days: float,
    hosts: Sequence[str],
    not_before: dt.datetime | None = None,
) -> tuple[bytes, bytes]:
    """(cert PEM, key PEM) of identity `name` signed by the CA; `hosts` go in its subjectAltName (the manager's:
    the names a client checks when it connects to the hub; the others get their CN as a DNS name)."""
    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before or _now() - dt.timedelta(minutes=5)
    usage = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if name == MANAGER else [])
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_encipherment=False,
                content_commitment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
        .add_extension(_san(hosts if name == MANAGER else [name]), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return cert.public_bytes(serialization.Encoding.PEM), _key_pem(key)


def _new_ca(days: float) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    start = _now() - dt.timedelta(minutes=5)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                key_encipherment=False,
                content_commitment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def _load_ca(cert_dir: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        cert = x509.load_pem_x509_certificate((cert_dir / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key((cert_dir / "ca.key").read_bytes(), None)
    except (OSError, ValueError) as exc:
        raise InputError(f"{cert_dir}: cannot read the lab CA (ca.pem, ca.key): {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise InputError(f"{cert_dir / 'ca.key'}: not an EC private key")
    return cert, key


def create(
    cert_dir: str | Path,
    drones: Sequence[str],
    *,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: float = DEFAULT_DAYS,
    new_ca: bool = False,
) -> list[Path]:
    """Write the certificates of the manager (its subjectAltName = `hosts`), the observer and one planner per
    drone into `cert_dir`, valid `days` days, signed by the CA there (a new CA if there is none, or `new_ca`).
    Existing identities are re-issued (rotation). Returns the certificate files written."""
    cert_dir = Path(cert_dir)
    names = [MANAGER, OBSERVER, *(planner_name(d) for d in drones)]
    if not days > 0:
        raise InputError(f"certificate validity must be a positive number of days, got {days!r}")
    try:
        cert_dir.mkdir(parents=True, exist_ok=True)
        os.chmod(cert_dir, 0o700)
        if new_ca or not (cert_dir / "ca.pem").exists():
            ca_cert, ca_key = _new_ca(max(days, 3 * DEFAULT_DAYS))
            _write(cert_dir / "ca.key", _key_pem(ca_key), 0o600)
            _write(cert_dir / "ca.pem", ca_cert.public_bytes(serialization.Encoding.PEM), 0o644)
        else:
            ca_cert, ca_key = _load_ca(cert_dir)
        written = []
        for name in names:
            cert_pem, key_pem = _issue(ca_cert, ca_key, name, days, hosts)
            _write(cert_dir / f"{name}.key", key_pem, 0o600)
            _write(cert_dir / f"{name}.pem", cert_pem, 0o644)
            written.append(cert_dir / f"{name}.pem")
    except OSError as exc:
        raise InputError(f"{cert_dir}: cannot write certificates: {exc.strerror or exc}") from None
    return written


def issue(
    cert_dir: str | Path,
    name: str,
    *,
    days: float = DEFAULT_DAYS,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    not_before: dt.datetime | None = None,
    out_name: str | None = None,
) -> Path:
    """Issue one identity `name` from the CA in `cert_dir` (written as `out_name` or `name`).pem/.key); its
    certificate file. Tests use not_before/out_name to make expired or misnamed certificates."""
    cert_dir = Path(cert_dir)
    ca_cert, ca_key = _load_ca(cert_dir)
    cert_pem, key_pem = _issue(ca_cert, ca_key, name, days, hosts, not_before)
    stem = out_name or name
    _write(cert_dir / f"{stem}.key", key_pem, 0o600)
    _write(cert_dir / f"{stem}.pem", cert_pem, 0o644)
    return cert_dir / f"{stem}.pem"


def identity(cert_dir: str | Path, name: str) -> Identity:
    """The checked identity `name` ('manager', 'observer', 'planner-<drone>') from `cert_dir`; InputError naming
    the file if it is missing, unreadable, not issued by the directory's CA, outside its validity, issued to
    another name, or if its private key is readable by group or others."""
    cert_dir = Path(cert_dir)
    name = check_name(name)
    ca_path, cert_path, key_path = cert_dir / "ca.pem", cert_dir / f"{name}.pem", cert_dir / f"{name}.key"
    for path in (ca_path, cert_path, key_path):
        if not path.is_file():
            raise InputError(
                f"{path}: no such certificate file for bus identity {name!r} "
                f"(create them with `tello-fleet certs {cert_dir}`)"
            )
    try:
        ca = x509.load_pem_x509_certificate(ca_path.read_bytes())
    except (OSError, ValueError) as exc:
        raise InputError(f"{ca_path}: not a readable PEM certificate ({exc})") from None
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    except (OSError, ValueError) as exc:
        raise InputError(f"{cert_path}: not a readable PEM certificate ({exc})") from None
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise InputError(f"{cert_path}: not issued by the lab CA {ca_path}") from None
    now = _now()
    for path, c in ((ca_path, ca), (cert_path, cert)):
        if now > c.not_valid_after_utc:
            raise InputError(
                f"{path}: certificate expired on {c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC "
                f"(rotate it: `tello-fleet certs {cert_dir}`)"
            )
        if now < c.not_valid_before_utc:
            raise InputError(f"{path}: certificate not valid before {c.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")
    cns = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if cns != [name]:
        raise InputError(
            f"{cert_path}: issued to common name {', '.join(map(str, cns)) or 'none'}, "
            f"not {name!r} (a certificate of another role or drone)"
        )
    mode = stat.S_IMODE(key_path.stat().st_mode)
    if mode & 0o077:
        raise InputError(f"{key_path}: private key is readable by others (mode {mode:04o}); chmod 600 it")
    try:
        key = serialization.load_pem_private_key(key_path.read_bytes(), None)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{key_path}: not a readable unencrypted PEM private key ({exc})") from None
    if key.public_key().public_numbers() != cert.public_key().public_numbers():  # type: ignore[union-attr]
        raise InputError(f"{key_path}: private key does not belong to {cert_path}")
    return Identity(name, ca_path, cert_path, key_path)
