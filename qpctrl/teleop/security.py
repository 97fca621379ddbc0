"""Keys for the link between the stations: a small CA, one certificate per station, message seals.

``qpctrl keys new DIR`` (:func:`make_keys`) writes

    DIR/ca.pem                      the CA's certificate (both stations trust it, and only it)
    DIR/ca.key                      the CA's private key (keep it off the stations; it signs new ones)
    DIR/slave.pem, DIR/slave.key    the slave station's certificate and private key
    DIR/master.pem, DIR/master.key  the master station's

Keys are EC P-256; every station certificate is valid as a TLS server and client (a Zenoh peer
both listens and connects) and names ``localhost``, 127.0.0.1 and any hosts given. Zenoh's own TLS
transport (``tls/HOST:PORT`` with ``enable_mtls``) then refuses any peer without a certificate
signed by that CA (:func:`tls_config`).

Above the transport, the master seals every message it sends the slave (:class:`Sealer`): an
ECDSA P-256 signature over the slave's challenge (a random number the slave chose when it
started, sent in every :class:`~qpctrl.teleop.messages.SlaveState`) and the message's bytes. The
slave binds its session to the public key of the master's :class:`~qpctrl.teleop.messages.Hello`
(with ``--tls``: the key of a master certificate signed by the CA, checked here; without: the key
the master made for this session) and admits only messages that key sealed for this challenge
(:mod:`qpctrl.teleop.admission`): a recording replayed to a fresh slave, or a second master, fails.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InvalidInput, QpctrlError

__all__ = ["make_keys", "add_station", "KeyDir", "load_key_dir", "tls_config", "Sealer",
           "open_seal", "verify_master_certificate", "SEAL_SIZE", "CHALLENGE_SIZE", "KeyError_"]

SEAL_SIZE = 64       # bytes: the P-256 signature r || s
CHALLENGE_SIZE = 16  # bytes: the slave's challenge
STATIONS = ("slave", "master")


class KeyError_(QpctrlError):
    """A key directory that cannot be used (missing file, wrong CA, unreadable key)."""


def _crypto() -> Any:
    try:
        import cryptography  # noqa: F401
    except ImportError as err:  # pragma: no cover - part of the net extra
        raise ImportError("keys and certificates need the cryptography package: "
                          "pip install 'qpctrl[net]'") from err
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec, utils
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    return x509, hashes, serialization, ec, utils, ExtendedKeyUsageOID, NameOID


def _write_key(path: Path, key: Any) -> None:
    _, _, serialization, *_ = _crypto()
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # private: owner only
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _cert(subject: str, key: Any, issuer_name: Any, issuer_key: Any, ca: bool,
          hosts: tuple[str, ...] = (), days: int = 825) -> Any:
    x509, hashes, _, _, _, EKU, NameOID = _crypto()
    now = datetime.datetime.now(datetime.UTC)
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "qpctrl"),
                      x509.NameAttribute(NameOID.COMMON_NAME, subject)])
    b = (x509.CertificateBuilder().subject_name(name).issuer_name(issuer_name or name)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5))
         .not_valid_after(now + datetime.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                          content_commitment=False, key_encipherment=False,
                                          data_encipherment=False, key_agreement=False,
                                          encipher_only=False, decipher_only=False), critical=True)
    else:
        sans: list[Any] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
        for h in hosts:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                sans.append(x509.DNSName(h))
        b = (b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
             .add_extension(x509.ExtendedKeyUsage([EKU.SERVER_AUTH, EKU.CLIENT_AUTH]), critical=False)
             .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                          content_commitment=False, key_encipherment=False,
                                          data_encipherment=False, key_agreement=True,
                                          encipher_only=False, decipher_only=False), critical=True))
    return b.sign(issuer_key or key, hashes.SHA256())


def make_keys(directory: str | Path, hosts: tuple[str, ...] = (), force: bool = False) -> list[Path]:
    """A new CA and a certificate and key for each station, in ``directory`` (see the module).

    Args:
        hosts: the stations' host names or IP addresses, added to each certificate's names.
        force: overwrite an existing CA (else an existing ``ca.pem`` is an error: new keys lock
            out every station holding the old ones).

    Returns:
        the files written.
    """
    x509, _, serialization, ec, *_ = _crypto()
    d = Path(directory)
    if (d / "ca.pem").exists() and not force:
        raise InvalidInput(f"{d}/ca.pem exists: these keys are in use; give another folder "
                           "(or remove the old keys first)")
    d.mkdir(parents=True, exist_ok=True)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = _cert("qpctrl link CA", ca_key, None, None, ca=True, days=3650)
    _write_key(d / "ca.key", ca_key)
    (d / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    files = [d / "ca.pem", d / "ca.key"]
    for station in STATIONS:
        files += add_station(d, station, hosts)
    return files


def add_station(directory: str | Path, name: str, hosts: tuple[str, ...] = ()) -> list[Path]:
    """Sign a certificate for one more station ``name`` (``slave``, ``master``, or e.g.
    ``master-2``) with the CA in ``directory``; returns ``[NAME.pem, NAME.key]``."""
    x509, _, serialization, ec, *_ = _crypto()
    d = Path(directory)
    if not name or not all(c.isalnum() or c in "-_" for c in name):
        raise InvalidInput(f"station name must be letters, digits, - or _, got {name!r}")
    try:
        ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
        ca_key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), None)
    except (OSError, ValueError) as err:
        raise KeyError_(f"{d}: no usable CA (ca.pem, ca.key): {err}; make one with "
                        f"`qpctrl keys new {d}`") from err
    key = ec.generate_private_key(ec.SECP256R1())
    role = "master" if name.startswith("master") else "slave" if name.startswith("slave") else name
    cert = _cert(f"qpctrl {role} {name}", key, ca.subject, ca_key, ca=False, hosts=hosts)
    _write_key(d / f"{name}.key", key)
    (d / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return [d / f"{name}.pem", d / f"{name}.key"]


@dataclass(frozen=True)
class KeyDir:
    """One station's view of a key directory: the CA, its certificate and its key (PEM files)."""

    ca: Path
    cert: Path
    key: Path
    station: str

    def certificate_der(self) -> bytes:
        x509, _, serialization, *_ = _crypto()
        return x509.load_pem_x509_certificate(self.cert.read_bytes()).public_bytes(
            serialization.Encoding.DER)

    def private_key(self) -> Any:
        _, _, serialization, *_ = _crypto()
        return serialization.load_pem_private_key(self.key.read_bytes(), None)


def load_key_dir(directory: str | Path, station: str) -> KeyDir:
    """The files of ``station`` in ``directory``, checked: they exist, the certificate is signed by
    the CA and belongs to the key. Raises :class:`KeyError_` naming what is wrong."""
    x509, _, serialization, ec, *_ = _crypto()
    d = Path(directory)
    kd = KeyDir(d / "ca.pem", d / f"{station}.pem", d / f"{station}.key", station)
    hint = f"make keys with `qpctrl keys new {d}` (and copy the folder to both stations)"
    for f in (kd.ca, kd.cert, kd.key):
        if not f.is_file():
            raise KeyError_(f"--tls {d}: {f.name} is missing; {hint}")
    try:
        ca = x509.load_pem_x509_certificate(kd.ca.read_bytes())
        cert = x509.load_pem_x509_certificate(kd.cert.read_bytes())
        key = serialization.load_pem_private_key(kd.key.read_bytes(), None)
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError) as err:
        raise KeyError_(f"--tls {d}: {kd.cert.name} is not a certificate of {kd.ca.name}'s CA, or a "
                        f"file is unreadable ({err}); {hint}") from err
    except Exception as err:  # cryptography's InvalidSignature
        raise KeyError_(f"--tls {d}: {kd.cert.name} is not signed by {kd.ca.name}; {hint}") from err
    if key.public_key().public_numbers() != cert.public_key().public_numbers():
        raise KeyError_(f"--tls {d}: {kd.key.name} is not the key of {kd.cert.name}; {hint}")
    return kd


def tls_config(keys: KeyDir) -> dict[str, Any]:
    """Zenoh's ``transport/link/tls`` for mutual TLS with ``keys`` (a peer both listens and
    connects, so it carries both pairs); names are not checked on connect (the CA is the trust:
    the stations' addresses need not be in their certificates)."""
    return {"root_ca_certificate": str(keys.ca), "enable_mtls": True,
            "listen_private_key": str(keys.key), "listen_certificate": str(keys.cert),
            "connect_private_key": str(keys.key), "connect_certificate": str(keys.cert),
            "verify_name_on_connect": False}


# ----------------------------------------------------------------------------------------------
# message seals


def _digest(challenge: bytes, data: bytes) -> bytes:
    return hashlib.sha256(b"qpctrl-seal\0" + challenge + data).digest()


class Sealer:
    """The master's seal: an ECDSA P-256 key (its certificate's, or a new one for this session).

    Args:
        keys: the master's :class:`KeyDir` (None: a key made for this session only).
    """

    def __init__(self, keys: KeyDir | None = None) -> None:
        _, _, serialization, ec, *_ = _crypto()
        if keys is not None:
            self._key = keys.private_key()
            self.credential = keys.certificate_der()  # what the Hello carries
            self.is_certificate = True
        else:
            self._key = ec.generate_private_key(ec.SECP256R1())
            self.credential = self._key.public_key().public_bytes(
                serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
            self.is_certificate = False

    def seal(self, challenge: bytes, data: bytes) -> bytes:
        """``data`` followed by its 64-byte seal for ``challenge``."""
        _, hashes, _, ec, utils, *_ = _crypto()
        sig = self._key.sign(_digest(challenge, data), ec.ECDSA(utils.Prehashed(hashes.SHA256())))
        r, s = utils.decode_dss_signature(sig)
        return data + r.to_bytes(32, "big") + s.to_bytes(32, "big")


def public_key_of(credential: bytes, ca: Path | None) -> tuple[Any, str]:
    """The public key a Hello's ``credential`` carries, and "" — or (None, why it is refused).

    With a CA (``--tls``): the credential must be a master certificate (DER) the CA signed, valid
    now. Without: a DER public key (trust on first use, loopback only)."""
    x509, _, serialization, ec, *_ = _crypto()
    try:
        if ca is None:
            key = serialization.load_der_public_key(credential)
        else:
            cert = x509.load_der_x509_certificate(credential)
            verify_master_certificate(cert, ca)
            key = cert.public_key()
    except Exception as err:  # noqa: BLE001 - a refusal, with its reason
        return None, f"credential refused: {err}"
    if not isinstance(key, ec.EllipticCurvePublicKey):
        return None, "credential refused: not an EC P-256 key"
    return key, ""


def verify_master_certificate(cert: Any, ca_path: Path) -> None:
    """Raise ValueError unless ``cert`` is signed by the CA in ``ca_path``, valid now, and a
    master's (its common name starts ``qpctrl master``)."""
    x509, *_, NameOID = _crypto()
    ca = x509.load_pem_x509_certificate(Path(ca_path).read_bytes())
    try:
        cert.verify_directly_issued_by(ca)
    except Exception as err:
        raise ValueError(f"not signed by this CA ({err.__class__.__name__})") from err
    now = datetime.datetime.now(datetime.UTC)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise ValueError("certificate expired or not yet valid")
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not cn or not str(cn[0].value).startswith("qpctrl master"):
        raise ValueError("not a master's certificate")


def open_seal(key: Any, challenge: bytes, sealed: bytes) -> bytes | None:
    """The data of ``sealed`` if ``key`` sealed it for ``challenge``, else None."""
    _, hashes, _, ec, utils, *_ = _crypto()
    if key is None or len(sealed) <= SEAL_SIZE:
        return None
    data, sig = sealed[:-SEAL_SIZE], sealed[-SEAL_SIZE:]
    der = utils.encode_dss_signature(int.from_bytes(sig[:32], "big"), int.from_bytes(sig[32:], "big"))
    try:
        key.verify(der, _digest(challenge, data), ec.ECDSA(utils.Prehashed(hashes.SHA256())))
    except Exception:  # noqa: BLE001 - InvalidSignature: not sealed by that key for this challenge
        return None
    return data
