"""Secure runs: TLS material, random passwords, and the Zenoh configs that use them.

:func:`write_material` makes, in one folder (mode 0700, secrets 0600):

- ``ca.pem`` (a CA made for this folder alone; its key is not kept), ``router-cert.pem`` and
  ``router-key.pem`` (the router's certificate, for the host names and addresses given);
- ``users.txt``: one random password per robot (``robot<k>``) and for the ``recorder``;
- ``router.json5``: TLS listener, user/password authentication against ``users.txt`` and
  default-deny access control (:func:`node.deploy.secure_config`: robot k may publish only
  under its own keys);
- ``<user>.json5`` for every user: a client config with its login and the CA to trust.

Every path inside the configs is absolute, so the same folder works on a host and in a
container that mounts it at the same path (``docker-compose.yml`` does). ``mrta run --secure``
makes a folder in its run folder; ``mrta secure-config`` makes one for a deployment.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

from .deploy import secure_config

DAYS = 30  # a run's certificates are made for the run; a deployment's are renewed with the command


@dataclass
class Material:
    folder: Path
    passwords: dict[str, str]

    def client_config(self, user: str) -> Path:
        return self.folder / f"{user}.json5"

    @property
    def router_config(self) -> Path:
        return self.folder / "router.json5"

    @property
    def users(self) -> Path:
        return self.folder / "users.txt"


def _write(path: Path, data: bytes | str, secret: bool = False) -> None:
    data = data.encode() if isinstance(data, str) else data
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600 if secret else 0o644)  # (an existing file keeps its mode otherwise)


def _certificates(hosts: list[str]) -> tuple[bytes, bytes, bytes]:
    """(CA certificate, router certificate, router key) as PEM; the router's names are ``hosts``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"mrta CA {secrets.token_hex(4)}")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                       crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, hosts[0])]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    pem = serialization.Encoding.PEM
    return (ca.public_bytes(pem), cert.public_bytes(pem),
            key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))


def write_material(folder: str | Path, robots: int, hosts: list[str] | None = None,
                   listen: str = "tls/0.0.0.0:7447") -> Material:
    """Make the folder described in the module's docstring for ``robots`` robots; the router's
    certificate is valid for ``hosts`` (names or addresses the robots connect to)."""
    if robots < 1:
        raise ValueError(f"robots must be at least 1, not {robots}")
    hosts = list(hosts or ["localhost", "127.0.0.1"])
    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    ca, cert, key = _certificates(hosts)
    _write(folder / "ca.pem", ca)
    _write(folder / "router-cert.pem", cert)
    _write(folder / "router-key.pem", key, secret=True)
    users = [f"robot{k}" for k in range(robots)] + ["recorder"]
    passwords = {u: secrets.token_urlsafe(18) for u in users}
    _write(folder / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()), secret=True)
    router = secure_config(robots, dictionary_file=str(folder / "users.txt"))
    router["listen"] = {"endpoints": [listen]}
    router["transport"]["link"] = {"tls": {"listen_private_key": str(folder / "router-key.pem"),
                                           "listen_certificate": str(folder / "router-cert.pem")}}
    head = (f"// Written by mrta ({robots} robots): TLS, a login per robot (users.txt) and default-deny\n"
            "// access control: robot k may publish only under its own keys. Keep this folder private.\n")
    _write(folder / "router.json5", head + json.dumps(router, indent=2) + "\n")
    for u, p in passwords.items():
        client = {"mode": "client",
                  "transport": {"auth": {"usrpwd": {"user": u, "password": p}},
                                "link": {"tls": {"root_ca_certificate": str(folder / "ca.pem"),
                                                 "verify_name_on_connect": True}}}}
        _write(folder / f"{u}.json5", json.dumps(client, indent=2) + "\n", secret=True)
    return Material(folder, passwords)


def material_files(folder: str | Path) -> list[Path]:
    """The files :func:`write_material` writes that are in ``folder`` (no other file there)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    named = re.compile(r"ca\.pem|router-cert\.pem|router-key\.pem|users\.txt|router\.json5|recorder\.json5"
                       r"|robot\d+\.json5")
    return sorted(f for f in folder.iterdir() if named.fullmatch(f.name) and f.is_file())


def tls_endpoint(endpoint: str) -> str:
    """``tcp/HOST:PORT`` as ``tls/HOST:PORT`` (a TLS endpoint stays as it is)."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        raise ValueError(f"endpoint {endpoint!r}: expected tcp/HOST:PORT or tls/HOST:PORT")
    return f"tls/{rest}"
