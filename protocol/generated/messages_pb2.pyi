# ruff: noqa
from foxglove_schemas_protobuf import CameraCalibration_pb2 as _CameraCalibration_pb2
from foxglove_schemas_protobuf import CompressedImage_pb2 as _CompressedImage_pb2
from foxglove_schemas_protobuf import RawImage_pb2 as _RawImage_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class FlightMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FLIGHT_MODE_UNSPECIFIED: _ClassVar[FlightMode]
    FLIGHT_MODE_HOVER: _ClassVar[FlightMode]
    FLIGHT_MODE_VELOCITY: _ClassVar[FlightMode]

class FeatureStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FEATURE_STATUS_UNSPECIFIED: _ClassVar[FeatureStatus]
    FEATURE_STATUS_TRACKED: _ClassVar[FeatureStatus]
    FEATURE_STATUS_LOST: _ClassVar[FeatureStatus]

class MapFusion(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MAP_FUSION_UNSPECIFIED: _ClassVar[MapFusion]
    MAP_FUSION_INDEPENDENT: _ClassVar[MapFusion]
    MAP_FUSION_INTERSECTION: _ClassVar[MapFusion]

class VehicleAction(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    VEHICLE_ACTION_UNSPECIFIED: _ClassVar[VehicleAction]
    VEHICLE_ACTION_ARM: _ClassVar[VehicleAction]
    VEHICLE_ACTION_DISARM: _ClassVar[VehicleAction]
    VEHICLE_ACTION_TAKEOFF: _ClassVar[VehicleAction]
    VEHICLE_ACTION_ENGAGE: _ClassVar[VehicleAction]
    VEHICLE_ACTION_HOLD: _ClassVar[VehicleAction]
    VEHICLE_ACTION_LAND: _ClassVar[VehicleAction]
FLIGHT_MODE_UNSPECIFIED: FlightMode
FLIGHT_MODE_HOVER: FlightMode
FLIGHT_MODE_VELOCITY: FlightMode
FEATURE_STATUS_UNSPECIFIED: FeatureStatus
FEATURE_STATUS_TRACKED: FeatureStatus
FEATURE_STATUS_LOST: FeatureStatus
MAP_FUSION_UNSPECIFIED: MapFusion
MAP_FUSION_INDEPENDENT: MapFusion
MAP_FUSION_INTERSECTION: MapFusion
VEHICLE_ACTION_UNSPECIFIED: VehicleAction
VEHICLE_ACTION_ARM: VehicleAction
VEHICLE_ACTION_DISARM: VehicleAction
VEHICLE_ACTION_TAKEOFF: VehicleAction
VEHICLE_ACTION_ENGAGE: VehicleAction
VEHICLE_ACTION_HOLD: VehicleAction
VEHICLE_ACTION_LAND: VehicleAction

class Header(_message.Message):
    __slots__ = ("stamp_ns", "seq", "source", "instance")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    INSTANCE_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    source: str
    instance: str
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., source: _Optional[str] = ..., instance: _Optional[str] = ...) -> None: ...

class Vector2(_message.Message):
    __slots__ = ("x", "y")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ...) -> None: ...

class Vector3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class VelocityCommand(_message.Message):
    __slots__ = ("header", "v_s_mps")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    V_S_MPS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    v_s_mps: Vector2
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., v_s_mps: _Optional[_Union[Vector2, _Mapping]] = ...) -> None: ...

class MasterState(_message.Message):
    __slots__ = ("header", "x_m", "x_m_dot", "r_m", "f_m", "feedback_enabled", "force_fresh", "tank_enabled", "tank_level", "coupling_energy", "tank_available", "force_stamp_ns", "force_applied_ns", "force_received_ns")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    X_M_FIELD_NUMBER: _ClassVar[int]
    X_M_DOT_FIELD_NUMBER: _ClassVar[int]
    R_M_FIELD_NUMBER: _ClassVar[int]
    F_M_FIELD_NUMBER: _ClassVar[int]
    FEEDBACK_ENABLED_FIELD_NUMBER: _ClassVar[int]
    FORCE_FRESH_FIELD_NUMBER: _ClassVar[int]
    TANK_ENABLED_FIELD_NUMBER: _ClassVar[int]
    TANK_LEVEL_FIELD_NUMBER: _ClassVar[int]
    COUPLING_ENERGY_FIELD_NUMBER: _ClassVar[int]
    TANK_AVAILABLE_FIELD_NUMBER: _ClassVar[int]
    FORCE_STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    FORCE_APPLIED_NS_FIELD_NUMBER: _ClassVar[int]
    FORCE_RECEIVED_NS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    x_m: _containers.RepeatedScalarFieldContainer[float]
    x_m_dot: _containers.RepeatedScalarFieldContainer[float]
    r_m: _containers.RepeatedScalarFieldContainer[float]
    f_m: _containers.RepeatedScalarFieldContainer[float]
    feedback_enabled: bool
    force_fresh: bool
    tank_enabled: bool
    tank_level: float
    coupling_energy: float
    tank_available: float
    force_stamp_ns: int
    force_applied_ns: int
    force_received_ns: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., x_m: _Optional[_Iterable[float]] = ..., x_m_dot: _Optional[_Iterable[float]] = ..., r_m: _Optional[_Iterable[float]] = ..., f_m: _Optional[_Iterable[float]] = ..., feedback_enabled: _Optional[bool] = ..., force_fresh: _Optional[bool] = ..., tank_enabled: _Optional[bool] = ..., tank_level: _Optional[float] = ..., coupling_energy: _Optional[float] = ..., tank_available: _Optional[float] = ..., force_stamp_ns: _Optional[int] = ..., force_applied_ns: _Optional[int] = ..., force_received_ns: _Optional[int] = ...) -> None: ...

class AssistiveForce(_message.Message):
    __slots__ = ("header", "f_a_n", "j_bar_mps", "features_in_view")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    F_A_N_FIELD_NUMBER: _ClassVar[int]
    J_BAR_MPS_FIELD_NUMBER: _ClassVar[int]
    FEATURES_IN_VIEW_FIELD_NUMBER: _ClassVar[int]
    header: Header
    f_a_n: Vector2
    j_bar_mps: Vector2
    features_in_view: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., f_a_n: _Optional[_Union[Vector2, _Mapping]] = ..., j_bar_mps: _Optional[_Union[Vector2, _Mapping]] = ..., features_in_view: _Optional[int] = ...) -> None: ...

class UavState(_message.Message):
    __slots__ = ("header", "position_m", "velocity_mps", "altitude_m", "mode")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    POSITION_M_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_MPS_FIELD_NUMBER: _ClassVar[int]
    ALTITUDE_M_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    position_m: Vector3
    velocity_mps: Vector3
    altitude_m: float
    mode: FlightMode
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., position_m: _Optional[_Union[Vector3, _Mapping]] = ..., velocity_mps: _Optional[_Union[Vector3, _Mapping]] = ..., altitude_m: _Optional[float] = ..., mode: _Optional[_Union[FlightMode, str]] = ...) -> None: ...

class GpsFix(_message.Message):
    __slots__ = ("header", "position_m", "position_covariance_m2")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    POSITION_M_FIELD_NUMBER: _ClassVar[int]
    POSITION_COVARIANCE_M2_FIELD_NUMBER: _ClassVar[int]
    header: Header
    position_m: Vector3
    position_covariance_m2: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., position_m: _Optional[_Union[Vector3, _Mapping]] = ..., position_covariance_m2: _Optional[_Iterable[float]] = ...) -> None: ...

class VelocityMeasurement(_message.Message):
    __slots__ = ("header", "velocity_mps", "velocity_covariance_m2ps2")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_MPS_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_COVARIANCE_M2PS2_FIELD_NUMBER: _ClassVar[int]
    header: Header
    velocity_mps: Vector3
    velocity_covariance_m2ps2: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., velocity_mps: _Optional[_Union[Vector3, _Mapping]] = ..., velocity_covariance_m2ps2: _Optional[_Iterable[float]] = ...) -> None: ...

class Bearings(_message.Message):
    __slots__ = ("header", "feature_ids", "bearings", "image_seq")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FEATURE_IDS_FIELD_NUMBER: _ClassVar[int]
    BEARINGS_FIELD_NUMBER: _ClassVar[int]
    IMAGE_SEQ_FIELD_NUMBER: _ClassVar[int]
    header: Header
    feature_ids: _containers.RepeatedScalarFieldContainer[int]
    bearings: _containers.RepeatedScalarFieldContainer[float]
    image_seq: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., feature_ids: _Optional[_Iterable[int]] = ..., bearings: _Optional[_Iterable[float]] = ..., image_seq: _Optional[int] = ...) -> None: ...

class CameraCalibration(_message.Message):
    __slots__ = ("header", "calibration")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_FIELD_NUMBER: _ClassVar[int]
    header: Header
    calibration: _CameraCalibration_pb2.CameraCalibration
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., calibration: _Optional[_Union[_CameraCalibration_pb2.CameraCalibration, _Mapping]] = ...) -> None: ...

class CameraImage(_message.Message):
    __slots__ = ("header", "image")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    image: _RawImage_pb2.RawImage
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., image: _Optional[_Union[_RawImage_pb2.RawImage, _Mapping]] = ...) -> None: ...

class CameraJpeg(_message.Message):
    __slots__ = ("header", "image")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    image: _CompressedImage_pb2.CompressedImage
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., image: _Optional[_Union[_CompressedImage_pb2.CompressedImage, _Mapping]] = ...) -> None: ...

class FeatureMap(_message.Message):
    __slots__ = ("header", "feature_ids", "positions_m", "covariances_m2", "status", "inverse_depth_per_m", "inverse_depth_var_per_m2", "reinitialisations_neighbours", "reinitialisations_gps")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FEATURE_IDS_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_M_FIELD_NUMBER: _ClassVar[int]
    COVARIANCES_M2_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    INVERSE_DEPTH_PER_M_FIELD_NUMBER: _ClassVar[int]
    INVERSE_DEPTH_VAR_PER_M2_FIELD_NUMBER: _ClassVar[int]
    REINITIALISATIONS_NEIGHBOURS_FIELD_NUMBER: _ClassVar[int]
    REINITIALISATIONS_GPS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    feature_ids: _containers.RepeatedScalarFieldContainer[int]
    positions_m: _containers.RepeatedScalarFieldContainer[float]
    covariances_m2: _containers.RepeatedScalarFieldContainer[float]
    status: _containers.RepeatedScalarFieldContainer[FeatureStatus]
    inverse_depth_per_m: _containers.RepeatedScalarFieldContainer[float]
    inverse_depth_var_per_m2: _containers.RepeatedScalarFieldContainer[float]
    reinitialisations_neighbours: int
    reinitialisations_gps: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., feature_ids: _Optional[_Iterable[int]] = ..., positions_m: _Optional[_Iterable[float]] = ..., covariances_m2: _Optional[_Iterable[float]] = ..., status: _Optional[_Iterable[_Union[FeatureStatus, str]]] = ..., inverse_depth_per_m: _Optional[_Iterable[float]] = ..., inverse_depth_var_per_m2: _Optional[_Iterable[float]] = ..., reinitialisations_neighbours: _Optional[int] = ..., reinitialisations_gps: _Optional[int] = ...) -> None: ...

class FleetMap(_message.Message):
    __slots__ = ("header", "feature_ids", "positions_m", "covariances_m2", "vehicles", "contributors", "fusion", "vehicle_map_stamps_ns", "vehicle_stale")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FEATURE_IDS_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_M_FIELD_NUMBER: _ClassVar[int]
    COVARIANCES_M2_FIELD_NUMBER: _ClassVar[int]
    VEHICLES_FIELD_NUMBER: _ClassVar[int]
    CONTRIBUTORS_FIELD_NUMBER: _ClassVar[int]
    FUSION_FIELD_NUMBER: _ClassVar[int]
    VEHICLE_MAP_STAMPS_NS_FIELD_NUMBER: _ClassVar[int]
    VEHICLE_STALE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    feature_ids: _containers.RepeatedScalarFieldContainer[int]
    positions_m: _containers.RepeatedScalarFieldContainer[float]
    covariances_m2: _containers.RepeatedScalarFieldContainer[float]
    vehicles: _containers.RepeatedScalarFieldContainer[str]
    contributors: _containers.RepeatedScalarFieldContainer[int]
    fusion: MapFusion
    vehicle_map_stamps_ns: _containers.RepeatedScalarFieldContainer[int]
    vehicle_stale: _containers.RepeatedScalarFieldContainer[bool]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., feature_ids: _Optional[_Iterable[int]] = ..., positions_m: _Optional[_Iterable[float]] = ..., covariances_m2: _Optional[_Iterable[float]] = ..., vehicles: _Optional[_Iterable[str]] = ..., contributors: _Optional[_Iterable[int]] = ..., fusion: _Optional[_Union[MapFusion, str]] = ..., vehicle_map_stamps_ns: _Optional[_Iterable[int]] = ..., vehicle_stale: _Optional[_Iterable[bool]] = ...) -> None: ...

class FeatureTruth(_message.Message):
    __slots__ = ("header", "feature_ids", "positions_m")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FEATURE_IDS_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_M_FIELD_NUMBER: _ClassVar[int]
    header: Header
    feature_ids: _containers.RepeatedScalarFieldContainer[int]
    positions_m: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., feature_ids: _Optional[_Iterable[int]] = ..., positions_m: _Optional[_Iterable[float]] = ...) -> None: ...

class VehicleCommand(_message.Message):
    __slots__ = ("header", "action", "takeoff_altitude_m")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    TAKEOFF_ALTITUDE_M_FIELD_NUMBER: _ClassVar[int]
    header: Header
    action: VehicleAction
    takeoff_altitude_m: float
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., action: _Optional[_Union[VehicleAction, str]] = ..., takeoff_altitude_m: _Optional[float] = ...) -> None: ...

class VehicleStatus(_message.Message):
    __slots__ = ("header", "autopilot", "connected", "armed", "mode", "heartbeat_age_s", "command_fresh", "streaming_s", "last_ack_command", "last_ack_result", "event", "roll_rad", "pitch_rad", "yaw_rad", "reconnections")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    AUTOPILOT_FIELD_NUMBER: _ClassVar[int]
    CONNECTED_FIELD_NUMBER: _ClassVar[int]
    ARMED_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    HEARTBEAT_AGE_S_FIELD_NUMBER: _ClassVar[int]
    COMMAND_FRESH_FIELD_NUMBER: _ClassVar[int]
    STREAMING_S_FIELD_NUMBER: _ClassVar[int]
    LAST_ACK_COMMAND_FIELD_NUMBER: _ClassVar[int]
    LAST_ACK_RESULT_FIELD_NUMBER: _ClassVar[int]
    EVENT_FIELD_NUMBER: _ClassVar[int]
    ROLL_RAD_FIELD_NUMBER: _ClassVar[int]
    PITCH_RAD_FIELD_NUMBER: _ClassVar[int]
    YAW_RAD_FIELD_NUMBER: _ClassVar[int]
    RECONNECTIONS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    autopilot: str
    connected: bool
    armed: bool
    mode: str
    heartbeat_age_s: float
    command_fresh: bool
    streaming_s: float
    last_ack_command: int
    last_ack_result: str
    event: str
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    reconnections: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., autopilot: _Optional[str] = ..., connected: _Optional[bool] = ..., armed: _Optional[bool] = ..., mode: _Optional[str] = ..., heartbeat_age_s: _Optional[float] = ..., command_fresh: _Optional[bool] = ..., streaming_s: _Optional[float] = ..., last_ack_command: _Optional[int] = ..., last_ack_result: _Optional[str] = ..., event: _Optional[str] = ..., roll_rad: _Optional[float] = ..., pitch_rad: _Optional[float] = ..., yaw_rad: _Optional[float] = ..., reconnections: _Optional[int] = ...) -> None: ...

class ServiceStatus(_message.Message):
    __slots__ = ("header", "drops_by_key")
    class DropsByKeyEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    HEADER_FIELD_NUMBER: _ClassVar[int]
    DROPS_BY_KEY_FIELD_NUMBER: _ClassVar[int]
    header: Header
    drops_by_key: _containers.ScalarMap[str, int]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., drops_by_key: _Optional[_Mapping[str, int]] = ...) -> None: ...

class OperatorInput(_message.Message):
    __slots__ = ("header", "deflection", "deadman", "pilot", "device")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    DEFLECTION_FIELD_NUMBER: _ClassVar[int]
    DEADMAN_FIELD_NUMBER: _ClassVar[int]
    PILOT_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    deflection: Vector2
    deadman: bool
    pilot: str
    device: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., deflection: _Optional[_Union[Vector2, _Mapping]] = ..., deadman: _Optional[bool] = ..., pilot: _Optional[str] = ..., device: _Optional[str] = ...) -> None: ...

class DeviceState(_message.Message):
    __slots__ = ("header", "x_m", "x_m_dot", "deadman", "f_m_rendered")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    X_M_FIELD_NUMBER: _ClassVar[int]
    X_M_DOT_FIELD_NUMBER: _ClassVar[int]
    DEADMAN_FIELD_NUMBER: _ClassVar[int]
    F_M_RENDERED_FIELD_NUMBER: _ClassVar[int]
    header: Header
    x_m: _containers.RepeatedScalarFieldContainer[float]
    x_m_dot: _containers.RepeatedScalarFieldContainer[float]
    deadman: bool
    f_m_rendered: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., x_m: _Optional[_Iterable[float]] = ..., x_m_dot: _Optional[_Iterable[float]] = ..., deadman: _Optional[bool] = ..., f_m_rendered: _Optional[_Iterable[float]] = ...) -> None: ...

class DeviceForce(_message.Message):
    __slots__ = ("header", "f_m", "hold_s")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    F_M_FIELD_NUMBER: _ClassVar[int]
    HOLD_S_FIELD_NUMBER: _ClassVar[int]
    header: Header
    f_m: _containers.RepeatedScalarFieldContainer[float]
    hold_s: float
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., f_m: _Optional[_Iterable[float]] = ..., hold_s: _Optional[float] = ...) -> None: ...
