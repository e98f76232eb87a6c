"""The 2-DOF helicopter as a URDF (robot_description) and its transforms (/tf and
/tf_static): a base, the yaw joint (continuous, about the vertical), the pitch joint (about
the horizontal pivot, limited by the pitch stops) and the two propellers at the ends of the
body. The geometry is the rig's outline for drawing, not the model's parameters: only the
joint names, axes and limits matter to a ROS tool. Angles in rad, lengths in m."""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

JOINTS = ("pitch", "yaw")  # JointState.name, in the order of the telemetry's y = (theta, psi)
BASE_FRAME = "base_link"
YAW_LINK, BODY_LINK = "yaw_link", "body_link"
PIVOT_Z = 0.32  # the yaw joint above the base's foot
PITCH_Z = 0.04  # the pitch pivot above the yaw joint
ARM = 0.24  # each propeller's distance from the pivot along the body

Quaternion = tuple[float, float, float, float]  # x, y, z, w
Vector = tuple[float, float, float]


@dataclass(frozen=True)
class Fixed:
    """A transform that never moves (a propeller on the body): on /tf_static."""

    parent: str
    child: str
    xyz: tuple[float, float, float]
    rotation: Quaternion


# the pitch propeller at the front pushes up (its disc horizontal), the yaw propeller at
# the back pushes sideways (its disc upright, turned about the body's axis)
PROPELLERS = (
    Fixed(BODY_LINK, "pitch_propeller", (ARM, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
    Fixed(BODY_LINK, "yaw_propeller", (-ARM, 0.0, 0.0),
          (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))),
)  # fmt: skip


def yaw_rotation(psi: float) -> Quaternion:
    """The yaw joint's rotation: psi about +z (the URDF axis 0 0 1)."""
    return (0.0, 0.0, math.sin(psi / 2), math.cos(psi / 2))


def pitch_rotation(theta: float) -> Quaternion:
    """The pitch joint's rotation: theta about -y (the URDF axis 0 -1 0), so that a
    positive pitch raises the nose (the pitch propeller's end) as in eq. (1)."""
    return (0.0, -math.sin(theta / 2), 0.0, math.cos(theta / 2))


def moving(
    theta: float, psi: float
) -> list[tuple[str, str, tuple[float, float, float], Quaternion]]:
    """The joints' transforms at (theta, psi): (parent, child, translation, rotation)."""
    return [
        (BASE_FRAME, YAW_LINK, (0.0, 0.0, PIVOT_Z), yaw_rotation(psi)),
        (YAW_LINK, BODY_LINK, (0.0, 0.0, PITCH_Z), pitch_rotation(theta)),
    ]


def _rpy(q: Quaternion) -> str:
    x, y, z, w = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return f"{roll:.6g} {pitch:.6g} {yaw:.6g}"


def urdf(pitch_stops: tuple[float, float], name: str = "heli_2dof") -> str:
    """The URDF of the rig, the pitch joint limited to `pitch_stops` (rad)."""
    lo, hi = pitch_stops

    def link(lname: str, geometry: str, xyz: str = "0 0 0", rpy: str = "0 0 0") -> str:
        return (
            f'  <link name="{lname}">\n    <visual>\n      <origin xyz="{xyz}" rpy="{rpy}"/>\n'
            f"      <geometry>{geometry}</geometry>\n    </visual>\n  </link>\n"
        )

    def joint(jname: str, kind: str, parent: str, child: str, xyz: tuple[float, ...],
              rpy: str = "0 0 0", extra: str = "") -> str:  # fmt: skip
        origin = " ".join(f"{v:.6g}" for v in xyz)
        return (
            f'  <joint name="{jname}" type="{kind}">\n    <parent link="{parent}"/>\n'
            f'    <child link="{child}"/>\n    <origin xyz="{origin}" rpy="{rpy}"/>\n'
            f"{extra}  </joint>\n"
        )

    body = [
        f"<?xml version=\"1.0\"?>\n<robot name={quoteattr(name)}>\n",
        link(BASE_FRAME, '<cylinder radius="0.12" length="0.04"/>', "0 0 0.02"),
        link(YAW_LINK, '<cylinder radius="0.015" length="0.3"/>', "0 0 -0.15"),
        link(BODY_LINK, f'<box size="{2 * ARM:.6g} 0.03 0.03"/>'),
        joint("yaw", "continuous", BASE_FRAME, YAW_LINK, (0.0, 0.0, PIVOT_Z),
              extra='    <axis xyz="0 0 1"/>\n'),
        joint("pitch", "revolute", YAW_LINK, BODY_LINK, (0.0, 0.0, PITCH_Z),
              extra='    <axis xyz="0 -1 0"/>\n'
              f'    <limit lower="{lo:.6g}" upper="{hi:.6g}" effort="24" velocity="10"/>\n'),
    ]  # fmt: skip
    for p in PROPELLERS:
        body.append(link(p.child, '<cylinder radius="0.1" length="0.005"/>'))
        body.append(joint(f"{p.child}_mount", "fixed", p.parent, p.child, p.xyz, _rpy(p.rotation)))
    body.append("</robot>\n")
    return "".join(body)
