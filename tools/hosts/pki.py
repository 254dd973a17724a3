"""`activeteleop pki init DIR` and `activeteleop pki issue NAME --dir DIR`: the certificate
authority and the certificates of the mutual-TLS links between the routers (docs/security.md).

- `init` makes the CA: DIR/ca.pem (its certificate, which every host gets) and DIR/ca.key (its
  private key, which stays with whoever issues certificates, mode 0600). An existing CA is
  never overwritten.
- `issue NAME` makes NAME.pem and NAME.key (0600) signed by the CA. The common name is NAME,
  a role of the access-control table (`ground`, `vehicle`, ...), which the routers' access
  control matches; the subject alternative names are the DNS names and IP addresses given
  (the address a peer dials must be among them: TLS checks it), NAME itself when none are.
  The certificate is good for client and server authentication (a router both listens and
  connects).

Keys are ECDSA P-256, signatures SHA-256; validity in days (`--days`, CA 3650, leaf 365).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_CERT, CA_KEY = "ca.pem", "ca.key"
CA_DAYS, LEAF_DAYS = 3650, 365
_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


class PkiError(ValueError):
    """A request the user must fix (an existing CA, a missing one, a bad name)."""


@dataclass(frozen=True)
class Issued:
    cert: Path
    key: Path


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _validity(days: int) -> tuple[dt.datetime, dt.datetime]:
    if days < 1:
        raise PkiError(f"--days must be at least 1, got {days}")
    now = dt.datetime.now(dt.UTC)
    return now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)


def init(directory: str | Path, days: int = CA_DAYS) -> Issued:
    """A new CA in directory (created if missing); PkiError if one is there already."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = d / CA_CERT, d / CA_KEY
    if cert_path.exists() or key_path.exists():
        raise PkiError(f"{d} already holds a CA ({CA_CERT}, {CA_KEY}); remove them to make "
                       "a new one (every certificate it issued then stops working)")
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "activeteleop CA")])
    not_before, not_after = _validity(days)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=False, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True,
                crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    _write_key(key_path, key)
    _write_cert(cert_path, cert)
    return Issued(cert_path, key_path)


def _alt_names(name: str, dns: list[str], ips: list[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = [x509.DNSName(n) for n in (dns or ([] if ips else [name]))]
    for ip in ips:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(ip)))
        except ValueError:
            raise PkiError(f"--ip {ip!r} is not an IP address") from None
    return out


def issue(directory: str | Path, name: str, dns: list[str] | None = None,
          ips: list[str] | None = None, days: int = LEAF_DAYS) -> Issued:
    """NAME.pem and NAME.key in directory, signed by its CA (module docstring)."""
    d = Path(directory)
    if not _NAME.match(name):
        raise PkiError(f"certificate name {name!r} must match {_NAME.pattern} (a role: "
                       "ground, vehicle, ...)")
    if name == "ca":
        raise PkiError("'ca' is the authority's own name")
    try:
        ca_cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
        ca_key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), password=None)
    except FileNotFoundError:
        raise PkiError(f"no CA in {d}: run `activeteleop pki init {d}` first") from None
    cert_path, key_path = d / f"{name}.pem", d / f"{name}.key"
    if key_path.exists():
        raise PkiError(f"{key_path} exists; remove {name}.pem and {name}.key to issue again "
                       "(docs/security.md: rotation)")
    key = ec.generate_private_key(ec.SECP256R1())
    not_before, not_after = _validity(days)
    not_after = min(not_after, ca_cert.not_valid_after_utc)
    ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(not_before).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=False,
                crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(_alt_names(name, dns or [], ips or [])),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ski),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write_key(key_path, key)
    _write_cert(cert_path, cert)
    return Issued(cert_path, key_path)


def main(args) -> int:
    """The CLI's `pki` subcommand (activeteleop/cli.py builds the parser)."""
    if args.pki_command == "init":
        made = init(args.dir, args.days or CA_DAYS)
        print(f"CA: {made.cert} (give to every host), {made.key} (keep private)")
        return 0
    made = issue(args.dir, args.name, args.dns, args.ip, args.days or LEAF_DAYS)
    print(f"{args.name}: {made.cert}, {made.key} (with {args.dir}/{CA_CERT} on its host)")
    return 0
