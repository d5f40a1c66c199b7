"""Certificates for a cell: a cell CA and one identity per host router, service and operator.

``hricell certs --config CELL.toml --out DIR`` (see docs/security.md).
"""

from tools.certs.core import CertificateAuthority, IssuedCert, issue_cert, load_ca, new_ca
from tools.certs.errors import CertError

__all__ = ["CertError", "CertificateAuthority", "IssuedCert", "issue_cert", "load_ca", "new_ca"]
