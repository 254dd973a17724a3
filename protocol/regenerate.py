"""Regenerate the committed Python code of the protocol schemas.

    python -m activeteleop.protocol.regenerate           # rewrite protocol/generated
    python -m activeteleop.protocol.regenerate --check   # exit 1 if the committed code is stale

The schemas live in ``proto/activeteleop/v1/*.proto`` (package ``activeteleop.v1``). They import
Foxglove schemas (``foxglove/RawImage.proto``, ...). The foxglove-schemas-protobuf wheel ships no
``.proto`` files, only generated Python modules, each holding its serialized FileDescriptorProto;
so protoc gets those descriptors (and their dependencies) as a FileDescriptorSet through
``--descriptor_set_in``: the schema compiled against is exactly the one the runtime loads.

protoc (the one bundled with grpcio-tools, run in-process) writes ``activeteleop/v1/X_pb2.py``
and ``.pyi``; then a deterministic post-processing step:

- ``from foxglove import X_pb2`` becomes ``from foxglove_schemas_protobuf import X_pb2`` (the
  Python package that registers ``foxglove/X.proto`` in the default descriptor pool);
- the module name given to the protobuf builder, ``activeteleop.v1.X_pb2``, becomes the real
  ``activeteleop.protocol.generated.X_pb2`` (so classes' ``__module__`` and pickling work);
- a ``# ruff: noqa`` line is added below protoc's banner (generated code is not linted);

and the files are written flat into ``generated/`` as ``activeteleop.protocol.generated.X_pb2``.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
import tempfile
from pathlib import Path

from activeteleop.protocol.descriptors import descriptor_set

HERE = Path(__file__).resolve().parent
PROTO_ROOT = HERE / "proto"
GENERATED_DIR = HERE / "generated"
#: The schema files, relative to PROTO_ROOT (their proto import path).
PROTO_FILES = ("activeteleop/v1/messages.proto",)
#: The Python package the generated modules live in.
GENERATED_PACKAGE = "activeteleop.protocol.generated"
#: proto import prefix -> Python package that provides the generated modules of that prefix.
EXTERNAL_PACKAGES = {"foxglove": "foxglove_schemas_protobuf"}
#: Marks the generated files as not to be linted; inserted after protoc's banner comments.
NOQA_LINE = "# ruff: noqa"

_IMPORT = re.compile(r'^import\s+"([^"]+)"\s*;', re.MULTILINE)


def generated_names() -> list[str]:
    """File names the regeneration writes into GENERATED_DIR."""
    names = []
    for proto in PROTO_FILES:
        stem = Path(proto).stem
        names += [f"{stem}_pb2.py", f"{stem}_pb2.pyi"]
    return sorted(names)


def _external_module(proto_path: str) -> str:
    """The Python module registering an imported external proto file, e.g.
    'foxglove/RawImage.proto' -> 'foxglove_schemas_protobuf.RawImage_pb2'."""
    prefix, _, rest = proto_path.partition("/")
    if prefix not in EXTERNAL_PACKAGES or "/" in rest:
        raise ValueError(f"no Python package known for the imported schema {proto_path!r}")
    return f"{EXTERNAL_PACKAGES[prefix]}.{Path(rest).stem}_pb2"


def external_imports() -> list[str]:
    """The external proto files imported by our schemas, sorted."""
    found = set()
    for proto in PROTO_FILES:
        text = (PROTO_ROOT / proto).read_text(encoding="utf-8")
        found.update(p for p in _IMPORT.findall(text) if p.split("/")[0] in EXTERNAL_PACKAGES)
    return sorted(found)


def external_descriptor_set() -> bytes:
    """FileDescriptorSet of the imported external schemas and of everything they import,
    dependencies first, taken from the installed Python packages."""
    return descriptor_set(
        importlib.import_module(_external_module(proto_path)).DESCRIPTOR
        for proto_path in external_imports()
    )


def protoc_args(out_dir: Path, descriptor_set: Path) -> list[str]:
    """Arguments of protoc (argv[0] included) writing the Python code and stubs into out_dir."""
    return [
        "protoc",
        f"--descriptor_set_in={descriptor_set}",
        f"-I{PROTO_ROOT}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        *PROTO_FILES,
    ]


def postprocess(text: str, proto_module: str) -> str:
    """The deterministic edits of the protoc output (see the module docstring).
    proto_module: the module path protoc assumed, e.g. 'activeteleop.v1.messages_pb2'."""
    for prefix, package in EXTERNAL_PACKAGES.items():
        text = re.sub(rf"^from {re.escape(prefix)} import ", f"from {package} import ", text,
                      flags=re.MULTILINE)
    stem = proto_module.rsplit(".", 1)[1]
    text = text.replace(f"'{proto_module}'", f"'{GENERATED_PACKAGE}.{stem}'")
    lines = text.splitlines(keepends=True)
    at = 0
    while at < len(lines) and lines[at].startswith("#"):
        at += 1
    lines.insert(at, NOQA_LINE + "\n")
    return "".join(lines)


def generate(out_dir: Path) -> list[Path]:
    """Run protoc and the post-processing; write the generated files into out_dir."""
    from grpc_tools import protoc  # dev dependency, needed only to regenerate

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory(prefix="activeteleop-protoc-") as tmp:
        tmp_path = Path(tmp)
        descriptor_set = tmp_path / "external.pb"
        descriptor_set.write_bytes(external_descriptor_set())
        raw = tmp_path / "out"
        raw.mkdir()
        status = protoc.main(protoc_args(raw, descriptor_set))
        if status != 0:
            raise RuntimeError(f"protoc failed with status {status}")
        for proto in PROTO_FILES:
            parent, stem = Path(proto).parent, Path(proto).stem
            proto_module = ".".join(parent.parts + (f"{stem}_pb2",))
            for suffix in (".py", ".pyi"):
                name = f"{stem}_pb2{suffix}"
                text = (raw / parent / name).read_text(encoding="utf-8")
                target = out_dir / name
                target.write_text(postprocess(text, proto_module), encoding="utf-8", newline="\n")
                written.append(target)
    return written


def stale_files(committed_dir: Path = GENERATED_DIR) -> list[str]:
    """Names of the generated files that differ from (or are missing in) committed_dir."""
    with tempfile.TemporaryDirectory(prefix="activeteleop-proto-check-") as tmp:
        fresh = {p.name: p.read_bytes() for p in generate(Path(tmp))}
    stale = []
    for name, data in sorted(fresh.items()):
        path = Path(committed_dir) / name
        if not path.is_file() or path.read_bytes() != data:
            stale.append(name)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m activeteleop.protocol.regenerate",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if the committed code differs")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files()
        for name in stale:
            print(f"stale: {GENERATED_DIR / name}", file=sys.stderr)
        return 1 if stale else 0
    for path in generate(GENERATED_DIR):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
