"""`activeteleop pki`: the CA, certificates whose common name is a role, and the errors."""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import stat
import subprocess
import sys
import time

import pytest
import zenoh
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.hosts import pki


def _cert(path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_a_certificate_is_signed_by_the_ca_and_names_its_role(tmp_path):
    ca = pki.init(tmp_path / "pki")
    made = pki.issue(tmp_path / "pki", "vehicle", ips=["10.77.0.2"], dns=["vehicle.local"])
    ca_cert, cert = _cert(ca.cert), _cert(made.cert)
    cert.verify_directly_issued_by(ca_cert)
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "vehicle"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("10.77.0.2")]
    assert san.get_values_for_type(x509.DNSName) == ["vehicle.local"]
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert ca_cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    key = serialization.load_pem_private_key(made.key.read_bytes(), password=None)
    assert key.public_key().public_numbers() == cert.public_key().public_numbers()
    for path in (ca.key, made.key):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    remaining = cert.not_valid_after_utc - dt.datetime.now(dt.UTC)
    assert dt.timedelta(days=364) < remaining <= dt.timedelta(days=365)


def test_without_addresses_the_name_itself_is_the_alternative_name(tmp_path):
    pki.init(tmp_path)
    cert = _cert(pki.issue(tmp_path, "ground").cert)
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["ground"]


def test_a_certificate_of_another_ca_does_not_verify(tmp_path):
    pki.init(tmp_path / "a")
    pki.init(tmp_path / "b")
    rogue = _cert(pki.issue(tmp_path / "b", "ground").cert)
    with pytest.raises(InvalidSignature):
        rogue.verify_directly_issued_by(_cert(tmp_path / "a" / "ca.pem"))


@pytest.mark.parametrize("call,match", [
    (lambda d: pki.init(d), "already holds a CA"),
    (lambda d: pki.issue(d, "Ground"), "must match"),
    (lambda d: pki.issue(d, "ca"), "the authority's own name"),
    (lambda d: pki.issue(d, "vehicle", ips=["10.0.0.300"]), "not an IP address"),
    (lambda d: pki.issue(d, "vehicle", days=0), "--days must be at least 1"),
    (lambda d: (pki.issue(d, "vision"), pki.issue(d, "vision")), "exists; remove"),
    (lambda d: pki.issue(d / "none", "vehicle"), "no CA in"),
])
def test_mistakes_are_refused_and_nothing_is_overwritten(tmp_path, call, match):
    pki.init(tmp_path)
    ca_before = (tmp_path / "ca.pem").read_bytes()
    with pytest.raises(pki.PkiError, match=match):
        call(tmp_path)
    assert (tmp_path / "ca.pem").read_bytes() == ca_before


def test_the_command_line(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "activeteleop", "pki", *args],
                              capture_output=True, text=True, timeout=60)

    assert run("init", str(tmp_path)).returncode == 0
    done = run("issue", "vehicle", "--dir", str(tmp_path), "--ip", "10.77.0.2")
    assert done.returncode == 0 and (tmp_path / "vehicle.pem").is_file(), done.stderr
    again = run("init", str(tmp_path))
    assert again.returncode == 2
    assert again.stderr.startswith("activeteleop pki: ") and "already holds a CA" in again.stderr


def _tls_config(mode: str, pki_dir, name: str, listen=(), connect=()):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("transport/link/tls", json.dumps(zenoh_config.mutual_tls(pki_dir, name)))
    return c


def test_zenoh_links_over_mutual_tls_with_these_certificates_and_refuses_another_ca(tmp_path):
    """A router (vehicle) listening on TLS and a client (ground): Zenoh takes the certificates
    as made, and a client with a certificate of another CA cannot connect."""

    import zenoh


    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    pki.init(ours)
    pki.init(theirs)
    for d, name in ((ours, "vehicle"), (ours, "ground"), (theirs, "ground")):
        pki.issue(d, name, ips=["127.0.0.1"])
    endpoint = f"tls/127.0.0.1:{zenoh_config.free_port()}"
    router = zenoh.open(_tls_config("router", ours, "vehicle", listen=[endpoint]))
    got: list[bytes] = []
    sub = router.declare_subscriber("pki-test/**", lambda s: got.append(s.payload.to_bytes()))
    try:
        client = zenoh.open(_tls_config("client", ours, "ground", connect=[endpoint]))
        try:
            deadline = time.monotonic() + 5
            while not got and time.monotonic() < deadline:
                client.put("pki-test/x", b"ground")
                time.sleep(0.1)
        finally:
            client.close()
        assert got and got[0] == b"ground"
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(_tls_config("client", theirs, "ground", connect=[endpoint]))
    finally:
        sub.undeclare()
        router.close()
