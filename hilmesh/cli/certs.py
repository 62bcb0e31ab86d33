"""`hilmesh certs ...`: a CA and daemon certificates for TLS / mutual TLS between labs."""

from __future__ import annotations

import argparse
import json

from hilmesh.mesh.security import certs


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "certs",
        help="make a CA and daemon certificates (TLS, mutual TLS)",
        description="A small CA for one deployment: every daemon gets a certificate whose CN is "
        "its name (stations by station name; coordinator, simhost, recorder, operator, router).",
    )
    sub = p.add_subparsers(dest="op", required=True, metavar="OP")
    init = sub.add_parser("init", help="create a CA in DIR (ca.pem, ca-key.pem)")
    init.add_argument("dir", metavar="DIR")
    init.add_argument("--name", default="hilmesh CA", help="the CA's common name")
    init.add_argument("--key", choices=certs.KEY_TYPES, default="ec", help="EC P-256 or RSA 3072")
    init.add_argument("--days", type=int, default=certs.CA_DAYS, help="validity (default 5 y)")
    init.add_argument("--force", action="store_true", help="replace an existing CA")
    issue = sub.add_parser("issue", help="issue NAME.pem / NAME-key.pem / NAME-client.json5")
    issue.add_argument("name", metavar="NAME", help="daemon name (the certificate's CN)")
    issue.add_argument("--ca", required=True, metavar="DIR", help="the CA folder")
    issue.add_argument("--out", metavar="DIR", help="where to write (default: the CA folder)")
    issue.add_argument(
        "--san",
        action="append",
        default=[],
        metavar="HOST",
        help="extra host name or IP address the certificate is valid for (repeatable); "
        "NAME, localhost, 127.0.0.1 and ::1 are always in",
    )
    issue.add_argument(
        "--no-default-san", action="store_true", help="leave out NAME and the loopback names"
    )
    issue.add_argument("--key", choices=certs.KEY_TYPES, default="ec")
    issue.add_argument("--days", type=int, default=certs.CERT_DAYS, help="validity (default 397)")
    issue.add_argument(
        "--password",
        action="store_true",
        help="also make a random password for NAME in the CA folder's users.txt and put it "
        "in the client config",
    )
    show = sub.add_parser("show", help="subject, issuer, validity and names of a certificate")
    show.add_argument("file", metavar="FILE")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.op == "init":
        files = certs.init_ca(
            args.dir, args.name, key_type=args.key, days=args.days, force=args.force
        )
        print(f"CA {args.name!r}: {files.cert} (key {files.key}, mode 0600)")
        return 0
    if args.op == "issue":
        done = certs.issue(
            args.name,
            args.ca,
            args.out,
            sans=args.san,
            default_sans=not args.no_default_san,
            key_type=args.key,
            days=args.days,
            password=args.password,
        )
        print(f"{done.name}: {done.cert} (key {done.key}, mode 0600)")
        print(f"client config: {done.client_config} (HILMESH_ZENOH_CONFIG={done.client_config})")
        if done.password is not None:
            print(f"password for {done.name} added to {done.ca.parent / 'users.txt'}")
        return 0
    print(json.dumps(certs.describe(args.file), indent=2))
    return 0
