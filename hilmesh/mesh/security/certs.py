"""A small certificate authority for a rig's Zenoh links (TLS and mutual TLS).

Labs rarely have a PKI for test benches, and Zenoh's TLS (rustls) is strict about what it
accepts: certificates must name the host in a subjectAltName (the CN alone is ignored), the CA
must be marked as a CA, and a client certificate needs the clientAuth usage. This module makes
exactly that: one CA per deployment, one certificate per daemon with CN = the daemon's name
(the router's access control matches `cert_common_names` against it).

Layout of a CA folder: `ca.pem`, `ca-key.pem` (0600); each issued NAME: `NAME.pem`,
`NAME-key.pem` (0600) and `NAME-client.json5`, a client Zenoh config naming those files.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import re
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec, rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.mesh.security import USERS_FILE

CA_DAYS = 5 * 365 + 1
CERT_DAYS = 397  # the longest validity current TLS clients accept for a leaf
KEY_TYPES = ("ec", "rsa")
DEFAULT_SANS = ("localhost", "127.0.0.1", "::1")
_NAME = re.compile(r"[A-Za-z0-9_-]+")
_DNS = re.compile(r"(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)(\.[A-Za-z0-9-]+)*")

PrivateKey = ec.EllipticCurvePrivateKey | rsa.RSAPrivateKey


class CertError(HilmeshError):
    """A CA or certificate cannot be made or read; the message names the file."""


@dataclass(frozen=True)
class CertFiles:
    """Where one certificate and its key are (PEM)."""

    cert: Path
    key: Path


@dataclass(frozen=True)
class Issued:
    """What `issue` wrote: the certificate, its key, the CA and a client Zenoh config."""

    name: str
    cert: Path
    key: Path
    ca: Path
    client_config: Path
    password: str | None = None


def ca_files(ca_dir: str | Path) -> CertFiles:
    folder = Path(ca_dir)
    return CertFiles(folder / "ca.pem", folder / "ca-key.pem")


def _new_key(kind: str) -> PrivateKey:
    if kind == "ec":
        return ec.generate_private_key(ec.SECP256R1())
    if kind == "rsa":
        return rsa.generate_private_key(public_exponent=65537, key_size=3072)
    raise ConfigError("certificate key", f"key type must be one of {', '.join(KEY_TYPES)}")


def _write_private(path: Path, data: bytes) -> None:
    """Write a secret with mode 0600 from the start (never readable by others, even briefly)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)
    os.chmod(path, 0o600)  # an existing file keeps its old mode through O_CREAT


def _key_pem(key: PrivateKey) -> bytes:
    # PKCS#8: the one private-key form rustls reads for both EC and RSA.
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _check_name(name: str) -> str:
    if not isinstance(name, str) or _NAME.fullmatch(name) is None:
        raise ConfigError(
            "certificate name", f"{name!r} must be letters, digits, '_' or '-' (a daemon name)"
        )
    return name


def init_ca(
    ca_dir: str | Path,
    name: str = "hilmesh CA",
    *,
    key_type: str = "ec",
    days: int = CA_DAYS,
    force: bool = False,
) -> CertFiles:
    """Create a CA (self-signed, pathLen 0: it signs daemon certificates, never other CAs)."""
    files = ca_files(ca_dir)
    if not force and (files.cert.exists() or files.key.exists()):
        raise CertError(f"{files.cert.parent}: a CA is already there (use --force to replace it)")
    key = _new_key(key_type)
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, name),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hilmesh"),
        ]
    )
    now = dt.datetime.now(dt.UTC)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))  # tolerate small clock skew
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(files.key, _key_pem(key))
    files.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return files


def load_ca(ca_dir: str | Path) -> tuple[x509.Certificate, PrivateKey]:
    files = ca_files(ca_dir)
    try:
        cert = x509.load_pem_x509_certificate(files.cert.read_bytes())
        key = serialization.load_pem_private_key(files.key.read_bytes(), password=None)
    except FileNotFoundError as exc:
        raise CertError(
            f"{exc.filename}: not found (create the CA with `hilmesh certs init {ca_dir}`)"
        ) from None
    except (ValueError, TypeError) as exc:
        raise CertError(f"{files.cert.parent}: unreadable CA certificate or key ({exc})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey | rsa.RSAPrivateKey):
        raise CertError(f"{files.key}: CA key must be EC or RSA")
    return cert, key


def _san_entries(sans: Iterable[str]) -> list[x509.GeneralName]:
    entries: list[x509.GeneralName] = []
    seen: set[str] = set()
    for raw in sans:
        text = raw.strip()
        if not text or text in seen:
            continue
        seen.add(text)
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(text.strip("[]"))))
            continue
        except ValueError:
            pass
        if _DNS.fullmatch(text) is None:
            raise ConfigError("--san", f"{text!r} is neither an IP address nor a host name")
        entries.append(x509.DNSName(text))
    return entries


def issue(
    name: str,
    ca_dir: str | Path,
    out_dir: str | Path | None = None,
    *,
    sans: Iterable[str] = (),
    default_sans: bool = True,
    key_type: str = "ec",
    days: int = CERT_DAYS,
    password: bool = False,
) -> Issued:
    """Issue a certificate for daemon `name` (CN = name), usable as TLS server and client.

    SANs: `name` itself (if it is a host name), localhost, 127.0.0.1, ::1 and `sans`. With
    `password`, a random password is added for `name` to the CA folder's users.txt (the router's
    usrpwd dictionary) and written into the client config.
    """
    _check_name(name)
    ca_cert, ca_key = load_ca(ca_dir)
    out = Path(out_dir) if out_dir is not None else Path(ca_dir)
    own = [name] if _DNS.fullmatch(name) else []  # a name with '_' is no host name
    names = [*own, *DEFAULT_SANS] if default_sans else []
    alt = _san_entries([*names, *sans])
    if not alt:
        raise ConfigError("--san", "a certificate needs at least one subjectAltName")
    key = _new_key(key_type)
    now = dt.datetime.now(dt.UTC)
    not_after = min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc)
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    cert = (
        x509.CertificateBuilder()
        .subject_name(
            x509.Name(
                [
                    x509.NameAttribute(NameOID.COMMON_NAME, name),
                    x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hilmesh"),
                ]
            )
        )
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=isinstance(key, rsa.RSAPrivateKey),
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(alt), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    cert_path, key_path = out / f"{name}.pem", out / f"{name}-key.pem"
    _write_private(key_path, _key_pem(key))
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    secret = add_user(ca_dir, name) if password else None
    client = out / f"{name}-client.json5"
    ca_path = ca_files(ca_dir).cert
    _write_private(client, client_config_text(name, ca_path, cert_path, key_path, secret).encode())
    return Issued(name, cert_path, key_path, ca_path, client, secret)


def add_user(ca_dir: str | Path, user: str, secret: str | None = None) -> str:
    """Set `user`'s password in the folder's usrpwd dictionary (0600); return the password."""
    _check_name(user)
    secret = secret or secrets.token_urlsafe(18)
    if ":" in secret or "\n" in secret:
        raise ConfigError("password", "must not contain ':' or a line break")
    path = Path(ca_dir) / USERS_FILE
    lines = []
    if path.exists():
        lines = [ln for ln in path.read_text().splitlines() if ln and ln.split(":")[0] != user]
    lines.append(f"{user}:{secret}")
    _write_private(path, ("\n".join(lines) + "\n").encode())
    return secret


def client_config_text(
    name: str, ca: Path, cert: Path, key: Path, password: str | None = None
) -> str:
    """A Zenoh client JSON5 config with mutual TLS (and usrpwd) for daemon `name`.

    It holds no endpoints and no mode: those come from the rig (`[mesh] connect`, tls/...).
    """
    tls = {
        "root_ca_certificate": str(ca.resolve()),
        "connect_certificate": str(cert.resolve()),
        "connect_private_key": str(key.resolve()),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    auth = (
        f"    auth: {{ usrpwd: {{ user: {json.dumps(name)}, "
        f"password: {json.dumps(password)} }} }},\n"
        if password
        else '    // auth: { usrpwd: { user: "NAME", password: "..." } },  // if the router asks\n'
    )
    body = ",\n".join(f"        {k}: {json.dumps(v)}" for k, v in tls.items())
    return (
        f"// Zenoh client config for {name}: mutual TLS with the rig's CA.\n"
        "// Use it with HILMESH_ZENOH_CONFIG=<this file>; endpoints come from the rig (tls/...).\n"
        "{\n"
        "  transport: {\n"
        f"    link: {{\n      tls: {{\n{body},\n      }},\n    }},\n"
        f"{auth}"
        "  },\n"
        "}\n"
    )


def describe(path: str | Path) -> dict[str, object]:
    """Subject CN, issuer CN, validity and SANs of a PEM certificate (for `certs show`)."""
    try:
        cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    except (OSError, ValueError) as exc:
        raise CertError(f"{path}: not a readable PEM certificate ({exc})") from None

    def cn(name: x509.Name) -> str:
        attrs = name.get_attributes_for_oid(NameOID.COMMON_NAME)
        return str(attrs[0].value) if attrs else ""

    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        sans = [str(v) for v in san.get_values_for_type(x509.DNSName)] + [
            str(v) for v in san.get_values_for_type(x509.IPAddress)
        ]
    except x509.ExtensionNotFound:
        sans = []
    try:
        ca = cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    except x509.ExtensionNotFound:
        ca = False
    return {
        "subject": cn(cert.subject),
        "issuer": cn(cert.issuer),
        "ca": ca,
        "not_before": cert.not_valid_before_utc.isoformat(),
        "not_after": cert.not_valid_after_utc.isoformat(),
        "sans": sans,
    }
