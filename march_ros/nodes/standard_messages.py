"""Standard ROS messages <-> state and control vectors (ROS-free: messages are read by attribute).

A ground robot speaks ``nav_msgs/Odometry`` (state) and ``geometry_msgs/Twist``
or ``TwistStamped`` (commands on ``cmd_vel``). The mapping to the vectors of a
system is a list of field names, one per state axis or control entry:

* state fields (:data:`STATE_FIELDS`): ``position.x``, ``position.y``,
  ``position.z``, ``yaw``, ``pitch``, ``roll`` (angles from the pose's
  quaternion, Z-Y-X convention, in ``[-pi, pi)``) and the twist's
  ``linear.x`` ... ``angular.z``. The unicycle's ``(x, y, theta)`` is
  ``["position.x", "position.y", "yaw"]`` (:data:`UNICYCLE_STATE_FIELDS`).
* control fields (:data:`CONTROL_FIELDS`): ``linear.x`` ... ``angular.z`` of a
  Twist. The unicycle's ``(v, omega)`` is ``["linear.x", "angular.z"]``
  (:data:`UNICYCLE_CONTROL_FIELDS`). Fields not in the mapping are 0 in an
  outgoing Twist and ignored in an incoming one.

:func:`parse_fields` checks a mapping (a ValueError names the parameter and the
known fields). Nothing here imports rclpy; the functions that build messages
take the message class or instance from the caller.
"""
from __future__ import annotations

import math

__all__ = ["STATE_FIELDS", "CONTROL_FIELDS", "UNICYCLE_STATE_FIELDS", "UNICYCLE_CONTROL_FIELDS",
           "wrap_angle", "yaw_from_quaternion", "euler_from_quaternion", "quaternion_from_yaw",
           "field_problem", "parse_fields", "odometry_to_state", "twist_to_control", "control_to_twist", "twist_of"]

_TWIST = ("linear.x", "linear.y", "linear.z", "angular.x", "angular.y", "angular.z")
#: the state fields an Odometry message offers
STATE_FIELDS = ("position.x", "position.y", "position.z", "yaw", "pitch", "roll") + _TWIST
#: the control fields a Twist message offers
CONTROL_FIELDS = _TWIST
UNICYCLE_STATE_FIELDS = ("position.x", "position.y", "yaw")
UNICYCLE_CONTROL_FIELDS = ("linear.x", "angular.z")


def wrap_angle(a: float) -> float:
    """``a`` mapped into ``[-pi, pi)``."""
    return (float(a) + math.pi) % (2.0 * math.pi) - math.pi


def euler_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` of a quaternion (Z-Y-X convention; it need not be normalised).

    yaw and roll are in ``[-pi, pi)`` (``+pi`` is reported as ``-pi``), pitch in ``[-pi/2, pi/2]``."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f"quaternion ({x}, {y}, {z}, {w}): must be finite and non-zero")
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wrap_angle(roll), pitch, wrap_angle(yaw)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """The heading (rotation about z) of a quaternion, in ``[-pi, pi)``."""
    return euler_from_quaternion(x, y, z, w)[2]


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of the rotation by ``yaw`` about z (``w >= 0`` for yaw in ``[-pi, pi]``)."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def field_problem(value, known=STATE_FIELDS, n: int | None = None) -> str | None:
    """What is wrong with a field mapping (a list of known field names without repeats, ``n`` of them if
    given), or None."""
    if isinstance(value, str) or not hasattr(value, "__iter__"):
        return f"give a list of field names of {list(known)}, got {value!r}"
    fields = [str(v) for v in value]
    bad = [f for f in fields if f not in known]
    if bad:
        return f"unknown field(s) {bad}; known: {list(known)}"
    if len(set(fields)) != len(fields):
        return f"a field appears twice in {fields}"
    if n is not None and len(fields) != n:
        return f"needs {n} fields (one per axis), got {len(fields)}: {fields}"
    return None


def parse_fields(value, name: str, known=STATE_FIELDS, n: int | None = None) -> tuple[str, ...]:
    """A field mapping checked (:func:`field_problem`); ValueError names the parameter ``name``."""
    problem = field_problem(value, known, n)
    if problem:
        raise ValueError(f"parameter {name}: {problem}")
    return tuple(str(v) for v in value)


def _vector_field(obj, field: str) -> float:
    part, comp = field.split(".")
    return float(getattr(getattr(obj, part), comp))


def odometry_to_state(msg, fields=UNICYCLE_STATE_FIELDS) -> list[float]:
    """The state vector of an Odometry message (see the module docstring for the fields)."""
    pose = msg.pose.pose
    q = pose.orientation
    angles = None
    out = []
    for f in fields:
        if f.startswith("position."):
            out.append(_vector_field(pose, f))
        elif f in ("roll", "pitch", "yaw"):
            if angles is None:
                roll, pitch, yaw = euler_from_quaternion(q.x, q.y, q.z, q.w)
                angles = {"roll": roll, "pitch": pitch, "yaw": yaw}
            out.append(angles[f])
        elif f in _TWIST:
            out.append(_vector_field(msg.twist.twist, f))
        else:
            raise ValueError(f"odometry field {f!r}: unknown; known: {list(STATE_FIELDS)}")
    return out


def twist_of(msg):
    """The Twist of a Twist or TwistStamped message."""
    return msg.twist if hasattr(msg, "header") and hasattr(msg, "twist") else msg


def twist_to_control(msg, fields=UNICYCLE_CONTROL_FIELDS) -> list[float]:
    """The control vector of a Twist or TwistStamped (``fields[i]`` is entry i)."""
    tw = twist_of(msg)
    return [_vector_field(tw, f) for f in fields]


def control_to_twist(u, msg, fields=UNICYCLE_CONTROL_FIELDS):
    """Write control ``u`` into the Twist or TwistStamped ``msg`` (other fields set to 0); return msg."""
    u = list(u)
    if len(u) != len(fields):
        raise ValueError(f"control has {len(u)} entries, the mapping {list(fields)} has {len(fields)}")
    tw = twist_of(msg)
    for f in _TWIST:
        part, comp = f.split(".")
        setattr(getattr(tw, part), comp, 0.0)
    for f, v in zip(fields, u):
        part, comp = f.split(".")
        setattr(getattr(tw, part), comp, float(v))
    return msg
