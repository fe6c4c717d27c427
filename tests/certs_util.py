"""Test-time certificates for the secured team: a CA, one cert per member, a stranger.

Made with the openssl CLI (the venv has no `cryptography`) into a temporary directory, so
no key is ever committed. Leaf certs carry the member's name as CN (what zenoh's ACL
matches in `cert_common_names`) and the addresses it listens on as SANs (what
`verify_name_on_connect` checks).
"""

from __future__ import annotations

import ipaddress
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

DAYS = "2"  # certificates outlive a test run, not a lab


def have_openssl() -> bool:
    return shutil.which("openssl") is not None


def _ssl(*args: str, cwd: Path) -> None:
    proc = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"openssl {' '.join(args[:2])}: {proc.stderr.strip()}")


@dataclass(frozen=True)
class Cert:
    name: str
    cert: Path
    key: Path


def make_ca(d: Path, name: str = "rtt-team-ca") -> Cert:
    d.mkdir(parents=True, exist_ok=True)
    key, crt = d / f"{name}.key", d / f"{name}.pem"
    _ssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
         "-nodes", "-keyout", str(key), "-out", str(crt), "-days", DAYS, "-subj", f"/CN={name}",
         "-addext", "basicConstraints=critical,CA:TRUE",
         "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)
    return Cert(name, crt, key)


def make_leaf(d: Path, ca: Cert, name: str, sans: list[str] = ("127.0.0.1",)) -> Cert:
    """A cert for `name` signed by `ca`, usable as TLS server and client (peers do both)."""
    key, csr, crt = d / f"{name}.key", d / f"{name}.csr", d / f"{name}.pem"
    _ssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}", cwd=d)
    alt = []
    for s in [*sans, "localhost"]:
        try:
            ipaddress.ip_address(s)
            alt.append(f"IP:{s}")
        except ValueError:
            alt.append(f"DNS:{s}")
    ext = d / f"{name}.ext"
    ext.write_text("basicConstraints=CA:FALSE\n"
                   "keyUsage=critical,digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n"
                   f"subjectAltName={','.join(dict.fromkeys(alt))}\n")
    _ssl("x509", "-req", "-in", str(csr), "-CA", str(ca.cert), "-CAkey", str(ca.key),
         "-CAcreateserial", "-out", str(crt), "-days", DAYS, "-extfile", str(ext), cwd=d)
    csr.unlink()
    return Cert(name, crt, key)


def tls_block(ca: Cert, me: Cert, verify_name: bool = True) -> dict:
    """The `transport/link/tls` section for a member: mutual TLS against the team CA."""
    return {
        "root_ca_certificate": str(ca.cert),
        "listen_private_key": str(me.key), "listen_certificate": str(me.cert),
        "connect_private_key": str(me.key), "connect_certificate": str(me.cert),
        "enable_mtls": True, "verify_name_on_connect": verify_name,
    }
