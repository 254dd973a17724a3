"""The Foxglove layout of the repo, ``deploy/foxglove/activeteleop-layout.json``, generated.

``python -m activeteleop.tools.dev.foxglove_layout`` writes it; ``--check`` only compares the
committed file with what would be written (exit 1 if it differs or if the layout references
a topic or field that nothing produces). In Foxglove: "Layouts" -> "Import from file", then
open the live `viz` service (``ws://127.0.0.1:8765``) or a recording made by the recorder;
both serve the same channels.

Built with foxglove-sdk's ``foxglove.layouts`` (the typed, programmatic layout format) and
written in the layout-file format that both Foxglove and Lichtblick import (`classic_layout`:
``configById``, ``globalVariables``, ``userNodes``, ``playbackConfig``, a mosaic ``layout``;
panel ids ``3D!scene``, ``Image!camera``, ``Plot!...``), for one vehicle (``uav1``):

- a 3D panel following the UAV frame (``uav1``, fixed frame ``world``) with the scene
  (``/uav1/scene``: body, path, footprint, force arrow, map ellipsoids, truth), the transforms
  (``/tf``), the camera calibration ``/uav1/camera/calibration`` drawn as a frustum, and a
  10 m grid in ``world`` covering the simulator's feature field (+-70 m);
- an Image panel of ``/uav1/camera/image`` with that calibration (so the scene, also enabled
  there, is projected into the image);
- four Plot panels: the assistive force F_a (x, y) and the master's force f_m[0], f_m[1] from
  the raw bus channels, chi_tot and the map RMSE from ``/uav1/estimation``, and the UAV's
  velocity, over the whole recording.

Checked in a Lichtblick 1.28.1 web build from source, with a 15 s recording of the sim stack:
every channel decodes; each panel carries both title keys (``foxglovePanelTitle`` and
Lichtblick's ``lichtblickPanelTitle``); the plots have no following window
(``followingViewWidth``: with a preloaded file Lichtblick never redraws a following plot, its
issue 960); the 3D and Image panels preload the transforms (``enablePreloading``, which
Lichtblick advises for transform topics). Its one remaining alert is a performance warning,
"High frequency topics detected" (the 200 Hz telemetry and commands are above its 60 Hz hint).

Message paths (Foxglove's FoxQL, the grammar of its message-path parser): ``topic.field.sub``,
a repeated field indexed as ``field[i]``. A topic needs no leading slash (``topicName -> id
slashID*``), so the raw channels, named after their bus keys, are used as they are
(``activeteleop/v1/uav1/estimator/force.f_a_n.x``); a topic is double-quoted when it has a
character outside ``[A-Za-z0-9_/]``: the current parser accepts ``-`` in names, older ones do
not, and a quoted topic parses in both (``"activeteleop/v1/uav1/uav-sim/state".velocity_mps.x``).
Field names are the protobuf fields' own (snake_case), as Foxglove shows them.

`problems` checks the layout against the code: every topic it names must be one the recorder
and viz produce (FoxgloveScene(...).topics or a key of codec.TOPIC_TYPES) and every plotted
field must exist (in the protobuf descriptor of the key's message type, or in the estimation
channel's JSON Schema) and be a number, so the layout cannot drift silently from the bus.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import foxglove.layouts as fl
from google.protobuf.descriptor import Descriptor, FieldDescriptor

from activeteleop import deploy
from activeteleop.protocol import codec, keys
from activeteleop.services.viz.scene import ESTIMATION_SCHEMA, WORLD_FRAME, FoxgloveScene

VEHICLE = "uav1"
LAYOUT_FILE = deploy.DIR / "foxglove" / "activeteleop-layout.json"

#: Characters of a topic that every version of Foxglove's message-path grammar takes unquoted.
_PLAIN_TOPIC = re.compile(r"^[A-Za-z0-9_/]+$")
#: A message path: a quoted or plain topic, then ``.field`` or ``.field[i]`` parts.
_MESSAGE_PATH = re.compile(
    r'^(?:"(?P<quoted>(?:[^"\\]|\\.)*)"|(?P<plain>[A-Za-z0-9_/-]+))'
    r"(?P<fields>(?:\.[A-Za-z0-9_-]+(?:\[\d+\])?)*)$")
_FIELD = re.compile(r"\.([A-Za-z0-9_-]+)(?:\[(\d+)\])?")

_NUMERIC = {FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT, FieldDescriptor.TYPE_INT32,
            FieldDescriptor.TYPE_INT64, FieldDescriptor.TYPE_UINT32, FieldDescriptor.TYPE_UINT64,
            FieldDescriptor.TYPE_SINT32, FieldDescriptor.TYPE_SINT64,
            FieldDescriptor.TYPE_FIXED32, FieldDescriptor.TYPE_FIXED64,
            FieldDescriptor.TYPE_SFIXED32, FieldDescriptor.TYPE_SFIXED64}


# ---- message paths -------------------------------------------------------------------------

def quote_topic(topic: str) -> str:
    """topic as the start of a message path: as is, or double-quoted (see the module doc)."""
    if _PLAIN_TOPIC.match(topic):
        return topic
    return '"' + topic.replace("\\", "\\\\").replace('"', '\\"') + '"'


def message_path(topic: str, fields: str) -> str:
    """The message path of fields (``.a.b[0]``) on topic."""
    return quote_topic(topic) + fields


def parse_message_path(path: str) -> tuple[str, list[tuple[str, int | None]]]:
    """(topic, [(field, index or None), ...]) of a message path; ValueError if it is not one
    of the simple paths this module writes."""
    m = _MESSAGE_PATH.match(path)
    if m is None:
        raise ValueError(f"not a simple message path: {path!r}")
    topic = m["plain"] if m["plain"] is not None else re.sub(r"\\(.)", r"\1", m["quoted"])
    parts = [(name, int(index) if index else None)
             for name, index in _FIELD.findall(m["fields"])]
    return topic, parts


# ---- the layout ----------------------------------------------------------------------------

def _topics(vehicle: str) -> dict[str, str]:
    return FoxgloveScene(vehicle).topics


def _series(topic: str, fields: str, label: str, color: str) -> fl.PlotSeries:
    return fl.PlotSeries(value=message_path(topic, fields), label=label, color=color,
                         enabled=True, timestamp_method="receiveTime")


def _plot(title: str, y_label: str, series: list[fl.PlotSeries]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=series, y_axis_label=y_label, x_axis_val="timestamp", show_legend=True,
        legend_display="floating", floating_legend_position="top-left",
        show_plot_values_in_legend=True, show_x_axis_labels=True, show_y_axis_labels=True,
        is_synced=True))


def build_layout(vehicle: str = VEHICLE) -> fl.Layout:
    """The layout for one vehicle (see the module doc)."""
    t = _topics(vehicle)
    three_d = fl.ThreeDeePanel(title="Scene", config=fl.ThreeDeeConfig(
        follow_tf=vehicle, fixed_frame=WORLD_FRAME, follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(distance=45.0, perspective=True, phi=55.0,
                                            theta_offset=45.0, target_offset=(0.0, 0.0, 0.0),
                                            fovy=45.0, near=0.5, far=5000.0),
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(
            visible=True, show_label=True, axis_size=1.5, label_size=0.5,
            enable_preloading=True)),
        layers={"grid": fl.BaseRendererGridLayerSettings(
            instance_id="grid", label="Grid (10 m)", visible=True, frame_id=WORLD_FRAME,
            size=200.0, divisions=20, line_width=1.0, color="#248effcc",
            position=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0), order=1)},
        topics={
            t["scene"]: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            # FrameTransforms topics carry only the common settings (visible).
            t["tf"]: fl.BaseRendererBaseSettings(visible=True),
            t["camera/calibration"]: fl.BaseRendererCameraTopicSettings(
                visible=True, distance=3.0, width=2.0, color="#ffff33ff"),
        }))
    image = fl.ImagePanel(title="Camera", config=fl.ImageConfig(
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(
            enable_preloading=True)),
        image_mode=fl.ImageModeConfig(image_topic=t["camera/image"],
                                      calibration_topic=t["camera/calibration"]),
        topics={t["scene"]: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    force_key = keys.key(vehicle, "estimator", "force")
    uav_key = keys.key(vehicle, "uav-sim", "state")
    master_key = keys.key(vehicle, "master", "state")
    plots = [
        _plot("Assistive force F_a", "N", [
            _series(force_key, ".f_a_n.x", "F_a x (east)", "#e6194b"),
            _series(force_key, ".f_a_n.y", "F_a y (north)", "#3cb44b")]),
        _plot("Estimation", "1/m, m", [
            _series(t["estimation"], ".chi_tot_per_m", "chi_tot (1/m)", "#f58231"),
            _series(t["estimation"], ".map_rmse_m", "map RMSE (m)", "#4363d8")]),
        _plot("UAV velocity", "m/s", [
            _series(uav_key, ".velocity_mps.x", "v x (east)", "#e6194b"),
            _series(uav_key, ".velocity_mps.y", "v y (north)", "#3cb44b")]),
        _plot("Master force f_m", "N", [
            _series(master_key, ".f_m[0]", "f_m[0]", "#911eb4"),
            _series(master_key, ".f_m[1]", "f_m[1]", "#42d4f4")]),
    ]
    top = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(proportion=1, content=image)])
    bottom = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=p) for p in plots])
    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=top), fl.SplitItem(proportion=2, content=bottom)]))


#: Panel types of the typed layout -> the panel ids of the layout file that Foxglove and
#: Lichtblick import ("Layouts" -> "Import from file").
CLASSIC_PANEL_TYPES = {"ThreeDee": "3D", "Image": "Image", "Plot": "Plot"}
#: The fields Lichtblick requires of an imported layout.
REQUIRED_FIELDS = ("configById", "globalVariables", "playbackConfig", "layout")


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-") or "panel"


def _mosaic(node: dict[str, Any], config_by_id: dict[str, Any]) -> Any:
    """The mosaic tree (a panel id, or a binary split with splitPercentage) of a typed
    layout node; each panel's config goes into config_by_id under its id."""
    if node.get("type") == "split":
        items = node["items"]
        if len(items) == 1:
            return _mosaic(items[0]["content"], config_by_id)
        total = sum(item["proportion"] for item in items)
        rest = {"type": "split", "direction": node["direction"], "items": items[1:]}
        return {"direction": node["direction"],
                "first": _mosaic(items[0]["content"], config_by_id),
                "second": _mosaic(rest, config_by_id),
                "splitPercentage": round(100.0 * items[0]["proportion"] / total, 3)}
    kind = CLASSIC_PANEL_TYPES.get(node["panelType"])
    if kind is None:
        raise ValueError(f"no panel type of the layout file for {node['panelType']!r}")
    panel_id = f"{kind}!{_slug(node.get('title', kind))}"
    if panel_id in config_by_id:
        raise ValueError(f"two panels would share the id {panel_id!r}")
    # Foxglove reads its own title key, Lichtblick (1.11 and later) its own
    config_by_id[panel_id] = {**node.get("config", {}), "foxglovePanelTitle": node["title"],
                              "lichtblickPanelTitle": node["title"]}
    return panel_id


def classic_layout(typed: dict[str, Any]) -> dict[str, Any]:
    """The typed layout of foxglove-sdk (``content``, ``version``) in the layout-file format
    that both Foxglove and Lichtblick import: ``configById`` (panel id ``<type>!<name>`` ->
    config), ``globalVariables``, ``userNodes``, ``playbackConfig`` and a mosaic ``layout``."""
    config_by_id: dict[str, Any] = {}
    mosaic = _mosaic(typed["content"], config_by_id)
    return {"configById": config_by_id, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}, "layout": mosaic}


def layout_dict(vehicle: str = VEHICLE) -> dict[str, Any]:
    """The layout as plain JSON data, in the layout-file format (classic_layout)."""
    return classic_layout(json.loads(build_layout(vehicle).to_json()))


def panel_ids(mosaic: Any) -> list[str]:
    """The panel ids of a mosaic tree, left to right."""
    if isinstance(mosaic, str):
        return [mosaic]
    return panel_ids(mosaic["first"]) + panel_ids(mosaic["second"])


def format_problems(data: dict[str, Any]) -> list[str]:
    """What Lichtblick's and Foxglove's import would refuse: a missing required field, a
    panel of the mosaic without its config or of an unknown type, a split without a valid
    direction or percentage."""
    out = [f"missing field {name!r}" for name in REQUIRED_FIELDS if name not in data]
    if out:
        return out

    def check(node: Any, where: str) -> None:
        if isinstance(node, str):
            if node not in data["configById"]:
                out.append(f"{where}: panel {node!r} has no config in configById")
            if node.split("!", 1)[0] not in CLASSIC_PANEL_TYPES.values():
                out.append(f"{where}: unknown panel type in {node!r}")
            return
        if not isinstance(node, dict) or node.get("direction") not in ("row", "column"):
            out.append(f"{where}: a split needs direction row or column")
            return
        pct = node.get("splitPercentage", 50)
        if not (isinstance(pct, int | float) and 0 < pct < 100):
            out.append(f"{where}: splitPercentage must be in (0, 100), got {pct!r}")
        check(node.get("first"), where + ".first")
        check(node.get("second"), where + ".second")
    check(data["layout"], "layout")
    unused = set(data["configById"]) - set(panel_ids(data["layout"])) if not out else set()
    out += [f"configById: {p!r} is not in the layout" for p in sorted(unused)]
    return out


def layout_text(vehicle: str = VEHICLE) -> str:
    """The file's text: pretty-printed with sorted keys and a final newline (deterministic)."""
    return json.dumps(layout_dict(vehicle), indent=2, sort_keys=True) + "\n"


# ---- what the layout references ------------------------------------------------------------

def references(node: Any) -> Iterator[tuple[str, str]]:
    """(what, topic or message path) of every reference in layout data: topic settings
    (``topics`` keys), image and calibration topics, plot series values."""
    if isinstance(node, dict):
        for name, value in node.items():
            if name == "topics" and isinstance(value, dict):
                yield from (("topic", topic) for topic in value)
            elif name in ("imageTopic", "calibrationTopic", "cameraInfoTopic") and value:
                yield "topic", value
            elif name == "paths" and isinstance(value, list):
                yield from (("path", s["value"]) for s in value if s.get("value"))
            yield from references(value)
    elif isinstance(node, list):
        for item in node:
            yield from references(item)


def produced_topics(vehicle: str = VEHICLE) -> set[str]:
    """The topics the recorder and viz produce for vehicle: the Foxglove channels of
    FoxgloveScene and the raw bus keys of codec.TOPIC_TYPES."""
    return set(_topics(vehicle).values()) | {keys.key(vehicle, service, topic)
                                            for service, topic in codec.TOPIC_TYPES}


def _protobuf_field_problem(descriptor: Descriptor, parts: list[tuple[str, int | None]]
                            ) -> str | None:
    for i, (name, index) in enumerate(parts):
        field = descriptor.fields_by_name.get(name)
        if field is None:
            return f"{descriptor.full_name} has no field {name}"
        repeated = field.is_repeated
        if repeated != (index is not None):
            return f"{descriptor.full_name}.{name} is {'' if repeated else 'not '}repeated"
        last = i == len(parts) - 1
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            if last:
                return f"{descriptor.full_name}.{name} is a message, not a number"
            descriptor = field.message_type
        elif not last or field.type not in _NUMERIC:
            return f"{descriptor.full_name}.{name} is not a number"
    return None


def _json_field_problem(schema: dict[str, Any], parts: list[tuple[str, int | None]]
                        ) -> str | None:
    for i, (name, index) in enumerate(parts):
        prop = schema.get("properties", {}).get(name)
        if prop is None:
            return f"{schema.get('title', 'object')} has no field {name}"
        kinds = prop.get("type")
        kinds = {kinds} if isinstance(kinds, str) else set(kinds or ())
        if index is not None:
            if "array" not in kinds:
                return f"{name} is not an array"
            prop = prop.get("items", {})
            kinds = {prop.get("type")} if isinstance(prop.get("type"), str) else set(
                prop.get("type") or ())
        if i < len(parts) - 1:
            schema = prop
        elif not kinds & {"number", "integer"}:
            return f"{name} is not a number"
    return None


def field_problem(topic: str, parts: list[tuple[str, int | None]],
                  vehicle: str = VEHICLE) -> str | None:
    """Why fields cannot be plotted from topic (None if they can)."""
    if not parts:
        return "no field to plot"
    if topic == _topics(vehicle)["estimation"]:
        return _json_field_problem(ESTIMATION_SCHEMA, parts)
    try:
        mtype = codec.message_type_for_key(topic)
    except ValueError:
        return "no known message type on this topic"
    return _protobuf_field_problem(mtype.DESCRIPTOR, parts)


def problems(data: dict[str, Any], vehicle: str = VEHICLE) -> list[str]:
    """Every reference of layout data to a topic nothing produces or to a field that does not
    exist or is not a number (empty: the layout matches the code)."""
    produced = produced_topics(vehicle)
    out = []
    for what, ref in references(data):
        if what == "topic":
            topic, parts = ref, None
        else:
            try:
                topic, parts = parse_message_path(ref)
            except ValueError as exc:
                out.append(str(exc))
                continue
        if topic not in produced:
            out.append(f"{ref}: topic {topic!r} is produced by neither the recorder nor viz")
        elif parts is not None and (why := field_problem(topic, parts, vehicle)):
            out.append(f"{ref}: {why}")
    return out


# ---- command line --------------------------------------------------------------------------

def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m activeteleop.tools.dev.foxglove_layout",
                                     description="write (or --check) the Foxglove layout")
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if the file is not what would be written")
    parser.add_argument("--out", default=str(LAYOUT_FILE), help=f"default {LAYOUT_FILE}")
    args = parser.parse_args(argv)
    out = Path(args.out)
    text = layout_text()
    bad = format_problems(json.loads(text)) + problems(json.loads(text))
    for line in bad:
        print(f"foxglove_layout: {line}", file=sys.stderr)
    if args.check:
        current = out.read_text() if out.exists() else None
        if current != text:
            print(f"foxglove_layout: {out} is out of date; run python -m "
                  "activeteleop.tools.dev.foxglove_layout", file=sys.stderr)
            return 1
        return 1 if bad else 0
    if bad:
        return 1
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"foxglove_layout: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
