"""The hop between the Origin gate and foxglove-sdk's server, made unusable by web pages.

The SDK's WebSocket server listens on an ephemeral loopback port that any page in the
operator's browser could find by scanning and open without an Origin check (origin_gate.py
guards only the viz port). So that server speaks TLS with a certificate made for this run
only (an EC key and a self-signed certificate for 127.0.0.1, in memory, never written): a
browser refuses a WebSocket to a certificate it does not trust, without asking, while the gate
trusts exactly this one (`client_context`). Local processes are inside the trust boundary
already (they share the loopback Zenoh bus).
"""

from __future__ import annotations

import datetime
import ipaddress
import ssl
from dataclasses import dataclass

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class InternalTls:
    cert_pem: bytes
    key_pem: bytes

    def client_context(self) -> ssl.SSLContext:
        """A client context that trusts this certificate only (and checks its address)."""
        context = ssl.create_default_context(cadata=self.cert_pem.decode())
        context.minimum_version = ssl.TLSVersion.TLSv1_2
        return context


def make_internal_tls(days: int = 30) -> InternalTls:
    """A fresh key and self-signed certificate for 127.0.0.1 (module doc)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "activeteleop viz (this run)")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(
                [x509.IPAddress(ipaddress.ip_address(LOOPBACK))]), critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    return InternalTls(
        cert_pem=cert.public_bytes(serialization.Encoding.PEM),
        key_pem=key.private_bytes(serialization.Encoding.PEM,
                                  serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))
