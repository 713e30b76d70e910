"""Writes the protobuf schemas `listen --mcap` records its frames, tags and poses with.

An MCAP channel in protobuf names its message type and carries, as its schema, a serialized
`google.protobuf.FileDescriptorSet` holding the type's .proto file and every file it imports.
Foxglove's schemas come from the PyPI package foxglove-schemas-protobuf (its compiled _pb2
modules); this script gathers each root type's files, imports first, and writes one set per
type into src/receiver/foxglove/, which the recorder includes in the binary. Run it again only
to move to another version of Foxglove's schemas:

    pip install foxglove-schemas-protobuf==0.4.0 protobuf
    python tools/interop/foxglove_descriptors.py
"""
from __future__ import annotations

import importlib
from pathlib import Path

from google.protobuf import descriptor_pb2

OUT = Path(__file__).resolve().parents[2] / "src" / "receiver" / "foxglove"
TYPES = ["CompressedImage", "ImageAnnotations", "PoseInFrame"]


def file_descriptor_set(descriptor) -> bytes:
    """The set of `descriptor`'s file and its imports, each once, imports before importers."""
    files, seen = [], set()

    def add(f):
        if f.name in seen:
            return
        seen.add(f.name)
        for dep in f.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        f.CopyToProto(proto)
        files.append(proto)

    add(descriptor.file)
    return descriptor_pb2.FileDescriptorSet(file=files).SerializeToString()


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name in TYPES:
        message = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
        data = file_descriptor_set(message.DESCRIPTOR)
        (OUT / f"{name}.fds").write_bytes(data)
        print(f"{OUT / (name + '.fds')}: foxglove.{name}, {len(data)} bytes")


if __name__ == "__main__":
    main()
