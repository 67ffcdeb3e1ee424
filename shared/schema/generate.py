"""Regenerate ``dextairity_pb2.py`` from ``dextairity.proto`` (needs the dev extra's
grpcio-tools). The Foxglove imports are resolved from foxglove-schemas-protobuf's own
descriptors, and the generated import is pointed at that package.

Usage::

    python -m shared.schema.generate            # rewrite dextairity_pb2.py
    python -m shared.schema.generate --check    # exit 1 if it is stale
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
PROTO = HERE / "dextairity.proto"
OUT = HERE / "dextairity_pb2.py"


def generate() -> str:
    from foxglove_schemas_protobuf import CompressedImage_pb2, RawImage_pb2
    from google.protobuf import descriptor_pb2, timestamp_pb2
    from grpc_tools import protoc

    fds = descriptor_pb2.FileDescriptorSet()
    for mod in (timestamp_pb2, CompressedImage_pb2, RawImage_pb2):
        fdp = descriptor_pb2.FileDescriptorProto()
        mod.DESCRIPTOR.CopyToProto(fdp)
        fds.file.append(fdp)
    with tempfile.TemporaryDirectory() as tmp:
        deps = Path(tmp) / "deps.binpb"
        deps.write_bytes(fds.SerializeToString())
        rc = protoc.main(
            [
                "protoc",
                f"--descriptor_set_in={deps}",
                f"--proto_path={HERE}",
                f"--python_out={tmp}",
                str(PROTO),
            ]
        )
        if rc != 0:
            raise RuntimeError(f"protoc failed on {PROTO} (exit {rc})")
        code = (Path(tmp) / "dextairity_pb2.py").read_text()
    for name in ("CompressedImage_pb2", "RawImage_pb2"):
        code = code.replace(
            f"from foxglove import {name}", f"from foxglove_schemas_protobuf import {name}"
        )
    return code


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check that the module is fresh")
    args = ap.parse_args(argv)
    code = generate()
    if args.check:
        fresh = OUT.exists() and OUT.read_text() == code
        stale = "STALE: run python -m shared.schema.generate"
        print(f"{OUT.name} is {'up to date' if fresh else stale}")
        return 0 if fresh else 1
    OUT.write_text(code)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
