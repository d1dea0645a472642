"""``forestdata inspect BAG --write-profile FILE``: a starting profile from a bag's topics.

Like rosbag2lerobot's ``scaffold``. Each topic role is filled by the bag's topic of a type the
converter reads for it (``ROLE_TYPES``): the first accepted type first, then a topic whose name
holds one of the role's hints (``NAME_HINTS``), then the one with the most messages. Ground
truth, terrain and the static transforms are taken by name only (``/tf`` has the type of
``/tf_static``, a SLAM output that of the ground truth). The TF frames come from the sensors'
message headers and the bag's ``/tf_static``; the failure detector's speed and rate limits
from its command, wheel odometry and IMU (``measured_limits``); as in the shipped profiles,
only what differs from the defaults is written, with comments saying what to check (the
robot, the extrinsics the bag lacks, the lidar model, limits it cannot measure, the sites).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from forestdata.conversion.bag import BagError, BagSet, TopicSummary, static_transforms
from forestdata.conversion.limits import DetectorLimits, detector_limits
from forestdata.conversion.ouster import PACKET_TYPE as OUSTER_PACKET
from forestdata.conversion.ouster import metadata_topic
from forestdata.conversion.profile import SENSORS, FramesConfig, LidarConfig, profile_from_dict
from forestdata.conversion.streams import read_small_streams

#: role -> the message types the converter reads for it, preferred first
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "lidar": (
        "velodyne_msgs/msg/VelodyneScan",
        "sensor_msgs/msg/PointCloud2",
        OUSTER_PACKET,
    ),
    "imu": ("sensor_msgs/msg/Imu", OUSTER_PACKET),
    "camera": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "command": ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"),
    "wheel_odometry": ("nav_msgs/msg/Odometry",),
    "ground_truth": ("nav_msgs/msg/Odometry",),
    "terrain": ("std_msgs/msg/String",),
    "tf_static": ("tf2_msgs/msg/TFMessage",),
}
#: the frames ouster-ros gives its sensors (its packets have no header)
OUSTER_FRAMES: dict[str, str] = {"lidar": "os_sensor", "imu": "os_imu"}
#: role -> words of a topic name that suggest the role
NAME_HINTS: dict[str, tuple[str, ...]] = {
    "lidar": ("velodyne", "lidar", "points", "ouster", "hesai", "cloud"),
    "imu": ("imu",),
    "camera": ("camera", "image", "compressed"),
    "command": ("cmd_vel", "cmd", "command"),
    "wheel_odometry": ("wheel", "velocity_controller", "odom"),
    "ground_truth": ("ground_truth", "truth", "gt"),
    "terrain": ("terrain",),
    "tf_static": ("tf_static",),
}
#: roles that take a topic only when its name holds a hint
BY_NAME: tuple[str, ...] = ("ground_truth", "terrain", "tf_static")
#: the order in which roles pick their topics (ground truth before the wheel odometry)
PICK_ORDER: tuple[str, ...] = (
    "lidar",
    "imu",
    "camera",
    "command",
    "ground_truth",
    "terrain",
    "tf_static",
    "wheel_odometry",
)
#: the order of the roles in the written file
WRITE_ORDER: tuple[str, ...] = (
    "lidar",
    "camera",
    "imu",
    "command",
    "wheel_odometry",
    "ground_truth",
    "terrain",
    "tf_static",
)


#: Velodyne product ids (byte 1205 of a data packet, the second factory byte) ->
#: velodyne-decoder model names (the HDL-64E does not give one)
VELODYNE_PRODUCTS: dict[int, str] = {
    0x21: "HDL32E",
    0x22: "VLP16",
    0x24: "PuckHiRes",
    0x28: "VLP32C",
    0xA1: "VLS128",
}


@dataclass
class RoleMatch:
    topic: str
    msgtype: str
    count: int  # messages
    others: list[str]  # other topics of an accepted type, not taken


def _scalar(text: str) -> str:
    """``text`` as a YAML scalar: plain for ROS names, else quoted."""
    return text if re.fullmatch(r"/?[A-Za-z][A-Za-z0-9_/]*", text) else json.dumps(text)


def _hinted(role: str, topic: str) -> bool:
    return any(h in topic.lower() for h in NAME_HINTS[role])


def match_roles(topics: list[TopicSummary]) -> dict[str, RoleMatch]:
    """role -> the topic that fills it (roles without a topic are left out)."""
    taken: set[str] = set()
    out: dict[str, RoleMatch] = {}
    for role in PICK_ORDER:
        types = ROLE_TYPES[role]
        cands = [t for t in topics if t.msgtype in types and t.topic not in taken]
        if role in BY_NAME:
            cands = [t for t in cands if _hinted(role, t.topic)]
        if not cands:
            continue
        cands.sort(
            key=lambda t: (types.index(t.msgtype), not _hinted(role, t.topic), -t.count, t.topic)
        )
        best = cands[0]
        out[role] = RoleMatch(best.topic, best.msgtype, best.count, [t.topic for t in cands[1:]])
        taken.add(cands[0].topic)
    return out


@dataclass
class FrameFindings:
    """What the bag says about the TF frames."""

    base: str  # the base frame the profile uses
    frames: dict[str, str] = field(default_factory=dict)  # sensor -> frame (differs from default)
    linked: dict[str, str] = field(default_factory=dict)  # sensor -> its /tf_static transform
    tf_frames: list[str] = field(default_factory=list)  # every frame of /tf_static
    header_frames: dict[str, str] = field(default_factory=dict)  # sensor -> header frame_id


def _first_message(bag: BagSet, topic: str):
    """The topic's first decodable message (``None`` without one)."""
    for _, _, msg in bag.messages({"x": topic}):
        return msg
    return None


def _header_frame(bag: BagSet, topic: str) -> str:
    """The ``header.frame_id`` of the topic's first decodable message ('' without one)."""
    header = getattr(_first_message(bag, topic), "header", None)
    return str(getattr(header, "frame_id", "")).lstrip("/")


def velodyne_model(bag: BagSet, topic: str) -> tuple[str | None, int | None]:
    """``(model name, product id)`` of a VelodyneScan topic from its first packet's factory
    byte; ``(None, id)`` for an id it does not know, ``(None, None)`` without a packet."""
    msg = _first_message(bag, topic)
    packets = getattr(msg, "packets", None)
    if packets is None or not len(packets) or len(packets[0].data) < 1206:
        return None, None
    product = int(packets[0].data[1205])
    return VELODYNE_PRODUCTS.get(product), product


def find_frames(bag: BagSet, matches: dict[str, RoleMatch]) -> FrameFindings:
    """The base and sensor frames: a sensor's default frame (``FramesConfig``) if
    ``/tf_static`` links it to the base, else its messages' header frame."""
    defaults = FramesConfig()
    tf = static_transforms(bag, matches["tf_static"].topic) if "tf_static" in matches else {}
    tf_frames = sorted({f for pair in tf for f in pair})
    base = defaults.base
    if tf and base not in tf_frames:  # the frame that is the parent of most transforms
        parents = [p for p, _ in tf]
        base = max(sorted(set(parents)), key=parents.count)
    found = FrameFindings(base, tf_frames=tf_frames)
    for sensor in SENSORS:
        if sensor not in matches:
            continue
        header = _header_frame(bag, matches[sensor].topic)
        if matches[sensor].msgtype == OUSTER_PACKET:
            header = OUSTER_FRAMES.get(sensor, header)
        if header:
            found.header_frames[sensor] = header
        for frame in dict.fromkeys([getattr(defaults, sensor), header]):
            pair = next((p for p in [(base, frame), (frame, base)] if p in tf), None)
            if frame and pair:
                found.linked[sensor] = f"{pair[0]} -> {pair[1]}"
                break
        else:
            frame = header or getattr(defaults, sensor)
        if frame != getattr(defaults, sensor):
            found.frames[sensor] = frame
    return found


def _topics_lines(matches: dict[str, RoleMatch]) -> list[str]:
    """The ``topics`` section, a comment per role on how it was matched."""
    lines = ["topics:"]
    for role in WRITE_ORDER:
        if role not in matches:
            lines.append(f"  # {role}: no topic of type {' or '.join(ROLE_TYPES[role])}")
            if role in BY_NAME:
                lines[-1] += f" named like {'/'.join(NAME_HINTS[role])}"
            continue
        m = matches[role]
        also = f"; also of an accepted type: {', '.join(m.others)}" if m.others else ""
        lines.append(f"  {role}:  # {m.msgtype}, {m.count} messages{also}")
        lines.append(f"    topic: {_scalar(m.topic)}")
        lines.append(f"    types: [{', '.join(ROLE_TYPES[role])}]")
        if role == "lidar":
            lines.append("    required: true")
        if role == "wheel_odometry":  # the ground truth has its type: never take it by type
            lines.append("    match_by_type: false")
    return lines


def _frames_lines(found: FrameFindings) -> list[str]:
    """The ``frames`` section (what differs from the defaults) and the extrinsics comments."""
    lines = ["# TF frames: with /tf_static they give the extrinsics (each sensor's pose in base)"]
    if found.tf_frames:
        lines.append(f"# /tf_static holds: {', '.join(found.tf_frames)}")
    frames = ({"base": found.base} if found.base != FramesConfig().base else {}) | found.frames
    if frames:
        items = ", ".join(f"{k}: {_scalar(v)}" for k, v in frames.items())
        lines.append(f"frames: {{{items}}}")
    missing = [s for s in SENSORS if s not in found.linked]
    for sensor, pair in found.linked.items():
        lines.append(f"# extrinsics.{sensor}: from /tf_static ({pair}); check it")
    if missing:
        lines.append(
            "# CHECK: not in /tf_static as a transform from the base frame (identity otherwise):"
        )
        lines.append(
            "# set the pose of each in base, [x, y, z, qw, qx, qy, qz] (m, unit quaternion):"
        )
        lines.append("# extrinsics:")
        lines += [f"#   {sensor}: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]" for sensor in missing]
    return lines


def _lidar_lines(bag: BagSet, lidar: RoleMatch) -> list[str]:
    """The ``lidar`` section: the Velodyne model read from the packets, when it differs from
    the default, and what to check."""
    default = LidarConfig()
    ranges = (
        "# The range kept when decoding: lidar.min_range / max_range "
        f"(default {default.min_range:g} .. {default.max_range:g} m)."
    )
    if lidar.msgtype == OUSTER_PACKET:
        return [*_ouster_lines(bag, lidar.topic), ranges]
    if lidar.msgtype != "velodyne_msgs/msg/VelodyneScan":
        return ["# PointCloud2 points: lidar.model is not used.", ranges]
    model, product = velodyne_model(bag, lidar.topic)
    known = f"velodyne-decoder's names: {', '.join(VELODYNE_PRODUCTS.values())}, HDL64E_S2, ..."
    if model is None:
        byte = "no packet" if product is None else f"unknown product id 0x{product:02x}"
        return [
            f"# CHECK the lidar model ({byte} in the packets; default {default.model}),",
            f"# {known}:",
            f"# lidar: {{model: {default.model}}}",
            ranges,
        ]
    lines = [
        f"# CHECK the lidar model: {model}, from the packets' product id 0x{product:02x}",
        f"# ({known}).",
        ranges,
    ]
    if model != default.model:
        lines.append(f"lidar: {{model: {model}}}")
    return lines


def measured_limits(bag: BagSet, matches: dict[str, RoleMatch]) -> DetectorLimits:
    """The failure detector's limits this bag's command, wheel odometry and IMU give
    (``limits.detector_limits`` with nothing set in a profile)."""
    roles = {r: matches[r].topic for r in ("imu", "command", "wheel_odometry") if r in matches}
    streams = read_small_streams(bag, roles, None, np.eye(4))  # |gyro|: any frame will do
    return detector_limits(
        None, None, streams.command, streams.wheel_odometry, streams.imu.finite().gyro
    )


def _limits_lines(limits: DetectorLimits) -> list[str]:
    """The ``odometry`` limits of the failure detector measured in the bag (the converter
    measures each bag the same way where the profile leaves them out), or what to check."""
    lines = [
        "# The failure detector: lidar odometry faster than odometry.max_speed (m/s) or turning",
        "# faster than odometry.max_rate (rad/s) between scans is a registration jump, its labels",
        "# dropped. Left out (null), each bag's are measured: 1.5 x its fastest command or wheel",
        "# odometry speed (command or gyro rate), at least 3 (conversion/limits.py).",
    ]
    values, unknown = {}, []
    for key, unit in (("max_speed", "m/s"), ("max_rate", "rad/s")):
        measured = getattr(limits, key.replace("max_", "measured_"))
        by = " / ".join(getattr(limits, key.replace("max_", "measured_") + "_by"))
        if measured is None:
            unknown.append(key)
            continue
        values[key] = math.ceil(10 * getattr(limits, key)) / 10
        lines.append(f"# {key}: this bag's fastest {by}: {measured:.2f} {unit}")
    if values:
        lines.append(f"odometry: {{{', '.join(f'{k}: {v:g}' for k, v in values.items())}}}")
    for key in unknown:
        what = "command or wheel odometry" if key == "max_speed" else "command or IMU"
        lines.append(
            f"# CHECK odometry.{key}: no {what} in the bag to measure it by, so the default 3 "
            "holds; set about 1.5 x the robot's top value (a limit under it drops the labels)"
        )
    return lines


def _ouster_lines(bag: BagSet, topic: str) -> list[str]:
    """What the profile says about Ouster packets: where their sensor metadata comes from."""
    meta = metadata_topic(topic)
    if meta in bag.reader.topics:
        return [
            f"# Ouster packets, decoded with the sensor metadata of {meta} "
            "(lidar.metadata: a JSON file instead)."
        ]
    return [
        f"# CHECK: Ouster packets without their metadata topic ({meta}): name the",
        "# sensor's JSON metadata file (it cannot convert without it):",
        'lidar: {metadata: "CHECK.json"}',
    ]


def _settings_lines(matches: dict[str, RoleMatch]) -> list[str]:
    """Comments on the other settings to check: terrain classes, sites."""
    lines = []
    if "terrain" in matches:
        lines.append("# terrain_classes: [names in index order]  (a name not listed: -1)")
    lines.append("# sites: {BAG_STEM: {site: NAME}}  (or sites.yaml beside the bags, or --site)")
    lines.append("# Every other setting has its default (conversion/profile.py).")
    return lines


def scaffold_profile(bag: BagSet, topics: list[TopicSummary], name: str) -> str:
    """The YAML text of a starting profile named ``name`` for the bag (``topics`` its
    ``topic_spans``); it loads with ``load_profile``. ``BagError`` without a lidar topic."""
    matches = match_roles(topics)
    source = ", ".join(str(p) for p in bag.paths)
    if "lidar" not in matches:
        have = ", ".join(f"{t.topic} [{t.msgtype}]" for t in topics) or "none"
        raise BagError(
            f"{source}: no lidar topic (types {', '.join(ROLE_TYPES['lidar'])}) to scaffold a "
            f"profile around; the bag has: {have}"
        )
    found = find_frames(bag, matches)
    lines = [
        f"# Profile scaffolded by `forestdata inspect --write-profile` from {source}.",
        "# Check the lines marked CHECK; convert with `forestdata convert ... --profile FILE`.",
        f"name: {json.dumps(name)}",
        'robot: ""  # CHECK: fill in the robot (free text)',
        *_topics_lines(matches),
        *_frames_lines(found),
        *_lidar_lines(bag, matches["lidar"]),
        *_limits_lines(measured_limits(bag, matches)),
        *_settings_lines(matches),
    ]
    text = "\n".join(lines) + "\n"
    profile_from_dict(yaml.safe_load(text), f"the scaffold of {name}", name)  # it loads
    return text


def write_profile(bag: BagSet, topics: list[TopicSummary], out: Path, overwrite: bool) -> Path:
    """Write ``scaffold_profile`` to ``out`` (``name``: its stem); an existing file is an
    error unless ``overwrite``."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists; pass --overwrite to replace it")
    text = scaffold_profile(bag, topics, out.stem)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return out
