"""Protobuf FileDescriptorSets, for protoc (regenerate) and for MCAP schemas (codec).

Kept apart from the generated code, so that regenerating works even when that code is stale.
"""

from __future__ import annotations

from collections.abc import Iterable

from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor


def descriptor_set(files: Iterable[FileDescriptor]) -> bytes:
    """Serialized FileDescriptorSet of the given schema files and everything they import,
    dependencies first (each file once)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor: FileDescriptor) -> None:
        if file_descriptor.name in seen:
            return
        seen.add(file_descriptor.name)
        for dep in file_descriptor.dependencies:
            add(dep)
        file_descriptor.CopyToProto(fds.file.add())

    for f in files:
        add(f)
    return fds.SerializeToString(deterministic=True)
