"""Field introspection for the message classes.

Every message class is a ``cyclonedds.idl.IdlStruct`` dataclass (cyclonedds does
the CDR). The ``ros_message`` decorator reads the class's IDL annotations once, at
class creation, and stores an immutable field table on the class; everything
ROS-specific (type names, ``ros2msg`` text, finiteness checks) is derived from it.
"""

import math
import typing
from typing import Any, Literal, NamedTuple, TypeVar

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, bounded_str, sequence

MsgT = TypeVar("MsgT", bound=IdlStruct)

# IDL primitive annotation names that are also ROS .msg primitive names.
_PRIMITIVES = frozenset(
    {"bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
     "float32", "float64"}
)
_FLOATS = frozenset({"float32", "float64"})

Container = Literal["", "array", "sequence"]


class FieldSpec(NamedTuple):
    """One field of a ROS message, as the .msg file would declare it."""

    name: str
    base: str  # primitive name ("float64", "string", ...) or nested "pkg/msg/Type"
    msg_type: type[IdlStruct] | None  # nested message class, None for primitives
    container: Container
    length: int  # fixed array length, 0 unless container == "array"

    @property
    def msg_type_text(self) -> str:
        """The field's type as written in a ros2msg definition, e.g. 'float64[36]'."""
        base = _short_type(self.base) if self.msg_type is not None else self.base
        if self.container == "array":
            return f"{base}[{self.length}]"
        if self.container == "sequence":
            return f"{base}[]"
        return base

    @property
    def is_float(self) -> bool:
        return self.base in _FLOATS


def _short_type(ros_type: str) -> str:
    """'geometry_msgs/msg/Pose' -> 'geometry_msgs/Pose' (the form .msg files use)."""
    pkg, _, name = ros_type.split("/")
    return f"{pkg}/{name}"


def _element(hint: Any) -> tuple[str, type[IdlStruct] | None]:
    """Base ROS type of a scalar (or container element) annotation."""
    if hint is bool:
        return "bool", None
    if hint is str:
        return "string", None
    if isinstance(hint, type) and issubclass(hint, IdlStruct):
        return ros_type_name(hint), hint
    if typing.get_origin(hint) is typing.Annotated:
        meta = hint.__metadata__[0]
        if isinstance(meta, str) and meta in _PRIMITIVES:
            return meta, None
        if isinstance(meta, bounded_str):  # string<=N: on the wire a string
            return "string", None
    raise TypeError(f"annotation {hint!r} has no ROS 2 .msg equivalent")


def _field_spec(name: str, hint: Any) -> FieldSpec:
    if hint is bytes:
        # Same CDR as sequence<uint8>, but cyclonedds cannot build DDS type info for it.
        raise TypeError(f"{name}: declare uint8[] as sequence[uint8] (see _blob.py), not bytes")
    if typing.get_origin(hint) is typing.Annotated:
        meta = hint.__metadata__[0]
        if isinstance(meta, array):
            base, nested = _element(meta.subtype)
            return FieldSpec(name, base, nested, "array", meta.length)
        if isinstance(meta, sequence):
            if meta.max_length is not None:
                raise TypeError(f"{name}: bounded sequences are not used in this package")
            base, nested = _element(meta.subtype)
            return FieldSpec(name, base, nested, "sequence", 0)
    base, nested = _element(hint)
    return FieldSpec(name, base, nested, "", 0)


def _dds_to_ros(idl_typename: str) -> str:
    """'nav_msgs.msg.dds_.Odometry_' -> 'nav_msgs/msg/Odometry'."""
    parts = idl_typename.replace("::", ".").split(".")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"{idl_typename!r} is not a ROS 2 DDS type name (pkg.msg.dds_.Type_)")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def ros_message(cls: type[MsgT]) -> type[MsgT]:
    """Class decorator: attach the ROS type name and field table to an IdlStruct dataclass."""
    hints = typing.get_type_hints(cls, include_extras=True)
    specs = tuple(_field_spec(name, hint) for name, hint in hints.items())
    # Only the fields that can hold floats, so is_finite skips ints/strings/headers.
    float_plan = tuple(
        (f.name, f.container != "", f.msg_type is not None)
        for f in specs
        if f.is_float or (f.msg_type is not None and f.msg_type.__ros_float_plan__)
    )
    # Plain class attributes (immutable tuples/str), set once; not dataclass fields.
    cls.__ros_type__ = _dds_to_ros(cls.__idl_typename__)
    cls.__ros_fields__ = specs
    cls.__ros_float_plan__ = float_plan
    return cls


def _cls(cls_or_msg: Any) -> type[IdlStruct]:
    cls = cls_or_msg if isinstance(cls_or_msg, type) else type(cls_or_msg)
    if "__ros_fields__" not in cls.__dict__:
        raise TypeError(f"{cls!r} is not a fitorobot_msgs_py message type")
    return cls


def message_fields(cls_or_msg: Any) -> tuple[FieldSpec, ...]:
    """The message's fields in wire order."""
    fields: tuple[FieldSpec, ...] = _cls(cls_or_msg).__ros_fields__
    return fields


def ros_type_name(cls_or_msg: Any) -> str:
    """ROS 2 type name, e.g. 'nav_msgs/msg/Odometry'."""
    cls = cls_or_msg if isinstance(cls_or_msg, type) else type(cls_or_msg)
    if "__ros_type__" in cls.__dict__:
        name: str = cls.__dict__["__ros_type__"]
        return name
    if isinstance(cls, type) and issubclass(cls, IdlStruct):
        return _dds_to_ros(cls.__idl_typename__)
    raise TypeError(f"{cls!r} is not a fitorobot_msgs_py message type")


def dds_type_name(cls_or_msg: Any) -> str:
    """DDS type name as rmw_cyclonedds_cpp registers it, e.g. 'nav_msgs::msg::dds_::Odometry_'."""
    return _cls(cls_or_msg).__idl_typename__.replace(".", "::")


def msg_definition(cls_or_msg: Any) -> str:
    """Complete ``ros2msg`` schema text, as MCAP / rosbag2 store it.

    Top-level definition first, then each dependency (depth-first, in order of first
    use) after a line of 80 '=' and 'MSG: pkg/Type'. Same layout and dependency order
    as rosbags' ``Typestore.generate_msgdef(..., ros_version=2)``.
    """
    root = _cls(cls_or_msg)
    deps: dict[str, str] = {}

    def body(cls: type[IdlStruct]) -> str:
        lines = []
        for f in message_fields(cls):
            if f.msg_type is not None and f.base not in deps:
                deps[f.base] = ""  # reserve the slot first: pre-order, like rosbags
                deps[f.base] = body(f.msg_type)
            lines.append(f"{f.msg_type_text} {f.name}")
        return "\n".join(lines) + "\n"

    text = body(root)
    sep = "=" * 80
    return text + "".join(f"{sep}\nMSG: {_short_type(name)}\n{d}" for name, d in deps.items())


def _finite_seq(values: Any) -> bool:
    if isinstance(values, np.ndarray):
        return bool(np.isfinite(values).all())
    return all(map(math.isfinite, values))


def _checker(cls: type) -> Any:
    """is_finite for one message class, generated once (like dataclasses' __init__): every
    float scalar at any depth is one term of ``x * 0.0`` summed (0.0 iff all are finite; a
    product cannot overflow), float arrays go through _finite_seq, sequences of nested
    messages through their own checker. Three to four times quicker than walking the
    field tables for each message, which every subscriber does for every message."""
    scalars: list[str] = []
    seqs: list[str] = []
    nested: list[tuple[str, type]] = []

    def walk(c: type, prefix: str) -> None:
        for name, is_container, is_nested in c.__ros_float_plan__:
            path = f"{prefix}.{name}"
            spec = next(f for f in c.__ros_fields__ if f.name == name)
            if is_nested and is_container:
                nested.append((path, spec.msg_type))
            elif is_nested:
                walk(spec.msg_type, path)
            elif is_container:
                seqs.append(path)
            else:
                scalars.append(path)

    walk(cls, "m")
    env: dict[str, Any] = {"_finite_seq": _finite_seq, "_nested": [_checker(c) for _, c in nested]}
    lines = ["def check(m):"]
    if scalars:
        lines.append("    if not (" + " + ".join(f"{p} * 0.0" for p in scalars) + ") == 0.0: return False")
    lines += [f"    if not _finite_seq({p}): return False" for p in seqs]
    lines += [f"    if not all(map(_nested[{k}], {p})): return False" for k, (p, _) in enumerate(nested)]
    lines.append("    return True")
    exec("\n".join(lines), env)  # generated from the class's own field table
    return env["check"]


def is_finite(msg: Any) -> bool:
    """True iff every float field, at any depth and inside arrays/sequences, is finite."""
    cls = type(msg)
    check = cls.__dict__.get("__ros_finite_check__")
    if check is None:
        check = _checker(cls)
        cls.__ros_finite_check__ = check  # a class attribute derived from the immutable field table
    return bool(check(msg))
