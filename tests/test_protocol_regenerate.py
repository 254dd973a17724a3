"""The committed generated code is what the schemas regenerate to, and imports cleanly."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import google.protobuf
import pytest

from activeteleop.protocol import codec, keys, regenerate
from activeteleop.protocol.generated import messages_pb2 as pb


def test_regenerating_changes_nothing(tmp_path):
    written = regenerate.generate(tmp_path)
    assert sorted(p.name for p in written) == regenerate.generated_names()
    for path in written:
        committed = regenerate.GENERATED_DIR / path.name
        assert committed.read_bytes() == path.read_bytes(), (
            f"{committed} is stale: run `python -m activeteleop.protocol.regenerate`"
        )
    assert regenerate.stale_files() == []


def test_no_stale_generated_modules():
    present = sorted(p.name for p in regenerate.GENERATED_DIR.iterdir() if "_pb2" in p.name)
    assert present == regenerate.generated_names()


def test_check_mode_of_the_command_line(tmp_path):
    assert regenerate.main(["--check"]) == 0


def test_postprocessing_maps_imports_and_module_name():
    text = (regenerate.GENERATED_DIR / "messages_pb2.py").read_text()
    assert "from foxglove import" not in text
    assert "from foxglove_schemas_protobuf import RawImage_pb2" in text
    assert "'activeteleop.protocol.generated.messages_pb2'" in text
    assert regenerate.NOQA_LINE in text.splitlines()[:10]
    assert pb.VelocityCommand.__module__ == "activeteleop.protocol.generated.messages_pb2"


def test_gencode_runtime_version_check_passes():
    """The generated module runs protobuf's gencode/runtime version check at import: it must
    pass (in a fresh interpreter, warnings as errors) and the runtime must not be older."""
    text = (regenerate.GENERATED_DIR / "messages_pb2.py").read_text()
    gen = tuple(int(x) for x in re.search(r"Protobuf Python Version: (\d+)\.(\d+)\.(\d+)",
                                          text).groups())
    runtime = tuple(int(x) for x in google.protobuf.__version__.split(".")[:3])
    assert gen[0] == runtime[0] and gen <= runtime
    code = ("import activeteleop.protocol.generated.messages_pb2 as m; "
            "assert m.CameraImage.DESCRIPTOR.fields_by_name['image'].message_type.full_name "
            "== 'foxglove.RawImage'")
    subprocess.run([sys.executable, "-W", "error", "-c", code], check=True,
                   cwd=Path(__file__).resolve().parents[1])


def test_every_message_has_a_header_as_field_1():
    for t in codec.MESSAGE_TYPES:
        field = t.DESCRIPTOR.fields_by_number[1]
        assert field.name == "header" and field.message_type is pb.Header.DESCRIPTOR


def test_field_numbers_are_disjoint_between_message_types():
    """Besides the header, no field number is used by two top-level message types: a payload
    of one type parsed as another carries only unknown fields."""
    owner: dict[int, str] = {}
    for t in codec.MESSAGE_TYPES:
        for number in t.DESCRIPTOR.fields_by_number:
            if number == 1:
                continue
            assert number not in owner, f"field {number} in {owner.get(number)} and {t}"
            owner[number] = t.DESCRIPTOR.name


def test_every_topic_has_a_message_type():
    topics = {(s, t) for s, ts in keys.TOPICS.items() for t in ts}
    assert set(codec.TOPIC_TYPES) == topics
    for service, topic in topics:
        k = keys.key("uav1", service, topic)
        assert codec.message_type_for_key(k) is codec.TOPIC_TYPES[(service, topic)]
    assert codec.message_type_for_key(keys.key("uav1", "vision", "status")) is pb.ServiceStatus
    with pytest.raises(ValueError):
        codec.message_type_for_key(keys.key("uav1", "vision", "nothing"))


def test_no_ned_on_the_bus():
    text = (regenerate.PROTO_ROOT / regenerate.PROTO_FILES[0]).read_text()
    names = [f.name for t in codec.MESSAGE_TYPES for f in t.DESCRIPTOR.fields]
    assert not [n for n in names if "ned" in n.split("_")]
    assert "syntax = \"proto3\";" in text and "package activeteleop.v1;" in text
