"""Regenerate ingest/recording/proto/dpp_pb2.py from ingest/recording/schemas/dpp.proto with grpc_tools.protoc.

Usage: python scripts/gen_protos.py [--check]

Idempotent: running it twice leaves the same bytes. With --check nothing is written; the
exit status is 1 if the checked-in module differs from what protoc produces now.
Needs grpcio-tools (a dev dependency).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCHEMA_DIR = ROOT / "ingest" / "recording" / "schemas"
OUT_DIR = ROOT / "ingest" / "recording" / "proto"
PROTOS = ["dpp.proto"]


def generate(out_dir: pathlib.Path) -> None:
    """Run protoc on PROTOS, writing <name>_pb2.py files into out_dir."""
    from grpc_tools import protoc  # imported here: only this script needs grpcio-tools

    args = ["protoc", f"-I{SCHEMA_DIR}", f"--python_out={out_dir}", *PROTOS]
    rc = protoc.main(args)
    if rc != 0:
        raise SystemExit(f"protoc failed with exit status {rc}: {' '.join(args)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare, write nothing")
    ns = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = pathlib.Path(tmp)
        generate(tmp_dir)
        stale = []
        for proto in PROTOS:
            name = proto.removesuffix(".proto") + "_pb2.py"
            new = (tmp_dir / name).read_bytes()
            target = OUT_DIR / name
            old = target.read_bytes() if target.exists() else None
            if old == new:
                continue
            stale.append(name)
            if not ns.check:
                target.write_bytes(new)
                print(f"wrote {target.relative_to(ROOT)}")
    if ns.check and stale:
        print(f"out of date: {', '.join(stale)}; run python scripts/gen_protos.py", file=sys.stderr)
        return 1
    if not stale:
        print("generated code is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
