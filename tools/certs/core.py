"""A cell's certificate authority and the certificates it issues (pure: time is passed in).

Every certificate is an ECDSA P-256 key with a SHA-256 signature, which rustls (the
TLS stack zenoh uses) accepts. Leaf certificates carry both ``serverAuth`` and
``clientAuth``: a router both listens (a server to its services) and connects to
other hosts' routers (a client), and the same identity is checked either way.
The common name is the identity the routers' access control matches on.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from dataclasses import dataclass

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from tools.certs.errors import CertError

__all__ = [
    "CertificateAuthority",
    "IssuedCert",
    "ca_cell_id",
    "common_name_of",
    "issue_cert",
    "load_ca",
    "new_ca",
]

#: Organisation of every certificate of a cell: ``hricell <cell id>``.
_ORG_PREFIX = "hricell "


@dataclass(frozen=True)
class IssuedCert:
    """A private key and its certificate.

    Attributes:
        key: The private key.
        cert: The certificate.
    """

    key: ec.EllipticCurvePrivateKey
    cert: x509.Certificate

    def cert_pem(self) -> bytes:
        """The certificate, PEM."""
        return self.cert.public_bytes(serialization.Encoding.PEM)

    def key_pem(self) -> bytes:
        """The private key, unencrypted PKCS#8 PEM (the file must be kept private)."""
        return self.key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )

    @property
    def common_name(self) -> str:
        """The subject's common name."""
        return common_name_of(self.cert)


@dataclass(frozen=True)
class CertificateAuthority(IssuedCert):
    """The cell's CA: a self-signed certificate that may sign leaf certificates only."""


def common_name_of(cert: x509.Certificate) -> str:
    """The subject's common name (``""`` if none)."""
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def _name(common_name: str, cell_id: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, _ORG_PREFIX + cell_id),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def new_ca(cell_id: str, now: dt.datetime, days: int) -> CertificateAuthority:
    """A new CA for ``cell_id``, valid from ``now`` for ``days`` days.

    Args:
        cell_id: The cell the CA belongs to (recorded in the subject).
        now: Start of validity (UTC; backdated 5 minutes for clock skew).
        days: Validity, days.
    """
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name(f"hricell {cell_id} CA", cell_id)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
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
    return CertificateAuthority(key=key, cert=cert)


def _san(names: tuple[str, ...]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for n in names:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def issue_cert(
    ca: CertificateAuthority,
    common_name: str,
    names: tuple[str, ...],
    now: dt.datetime,
    days: int,
) -> IssuedCert:
    """Issue a leaf certificate signed by ``ca``.

    Args:
        ca: The cell's CA.
        common_name: The identity (what access control matches on).
        names: DNS names and IP addresses the holder is reached at (subject
            alternative names; a TLS client checks the server's against the address
            it dialled). Empty for a holder that only connects.
        now: Start of validity (UTC; backdated 5 minutes for clock skew).
        days: Validity, days (capped at the CA's own expiry).

    Raises:
        CertError: The validity would start after the CA expires.
    """
    not_after = min(now + dt.timedelta(days=days), ca.cert.not_valid_after_utc)
    if not_after <= now:
        raise CertError(
            ca.common_name, f"expired on {ca.cert.not_valid_after_utc:%Y-%m-%d}; make a new CA"
        )
    key = ec.generate_private_key(ec.SECP256R1())
    ca_ski = ca.cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name, ca_cell_id(ca)))
        .issuer_name(ca.cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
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
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
    )
    if names:
        builder = builder.add_extension(x509.SubjectAlternativeName(_san(names)), critical=False)
    return IssuedCert(key=key, cert=builder.sign(ca.key, hashes.SHA256()))


def ca_cell_id(ca: IssuedCert) -> str:
    """The cell id a certificate was made for (from its organisation), or ``""``."""
    attrs = ca.cert.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)
    org = str(attrs[0].value) if attrs else ""
    return org[len(_ORG_PREFIX) :] if org.startswith(_ORG_PREFIX) else ""


def load_ca(cert_pem: bytes, key_pem: bytes, source: str) -> CertificateAuthority:
    """Read a CA written by :func:`new_ca` back.

    Raises:
        CertError: The files are not a PEM certificate and EC private key that belong
            together, or the certificate is not a CA.
    """
    try:
        cert = x509.load_pem_x509_certificate(cert_pem)
        key = serialization.load_pem_private_key(key_pem, password=None)
    except ValueError as exc:
        raise CertError(source, f"not a PEM certificate and key: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(source, "the CA key is not an EC key")
    if key.public_key().public_numbers() != cert.public_key().public_numbers():  # type: ignore[union-attr]
        raise CertError(source, "the CA key does not belong to the CA certificate")
    try:
        bc = cert.extensions.get_extension_for_class(x509.BasicConstraints).value
    except x509.ExtensionNotFound:
        bc = None
    if bc is None or not bc.ca:
        raise CertError(source, "the certificate is not a CA (basicConstraints ca=false)")
    return CertificateAuthority(key=key, cert=cert)
