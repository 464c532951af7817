"""A test CA and a server certificate for the fake Spot, made with the openssl command line.

The server certificate names api.spot.robot, auth.spot.robot and id.spot.robot, the authorities
bosdyn-client expects; the client trusts the CA through ``cert_resource_glob``.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

AUTHORITIES = ("api.spot.robot", "auth.spot.robot", "id.spot.robot")


@dataclass(frozen=True)
class Certs:
    ca_cert: Path
    server_cert: Path
    server_key: Path


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def make_certs(directory: Path) -> Certs:
    directory.mkdir(parents=True, exist_ok=True)
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.crt",
             "-days", "2", "-subj", "/CN=lastmeter fake Spot CA", cwd=directory)
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out", "server.csr",
             "-subj", "/CN=api.spot.robot", cwd=directory)
    (directory / "san.ext").write_text("subjectAltName=" + ",".join(f"DNS:{a}" for a in AUTHORITIES) + "\n")
    _openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", "server.crt", "-days", "2", "-extfile", "san.ext", cwd=directory)
    return Certs(directory / "ca.crt", directory / "server.crt", directory / "server.key")
