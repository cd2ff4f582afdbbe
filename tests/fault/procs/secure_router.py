"""The router of the secure profile, for the security tests: mTLS on a tls/ endpoint, the ACL on.

    secure_router.py CERT_DIR ENDPOINT ACL_FILE

Prints `ready` once listening and serves until its stdin closes.
"""

import sys

from adamap import security
from adamap.transport import Bus


def main(cert_dir: str, endpoint: str, acl_file: str) -> None:
    certs = security.load_certificates(cert_dir)
    with Bus(security.router_transport(certs, listen=endpoint, acl_file=acl_file)):
        print("ready", flush=True)
        sys.stdin.read()


if __name__ == "__main__":
    main(*sys.argv[1:4])
