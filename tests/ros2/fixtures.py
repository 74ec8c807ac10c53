#!/usr/bin/env python3
"""The fixtures of formation's ROS 2 encodings, made by independent code.

rosbags (its Jazzy typestore) serialises each message to CDR and computes each
type's RIHS01 hash; the official Zenoh client's zenoh.ext serialises an
rmw_zenoh attachment. The values are the ones the wire crate's unit tests
encode (wire/src/ros2/tests.rs); those tests compare byte for byte with
wire/src/ros2/fixtures.json, which this script prints:

    python3 tests/ros2/fixtures.py > wire/src/ros2/fixtures.json
"""
import json

from rosbags.typesys import Stores, get_typestore
import zenoh.ext as zext

ts = get_typestore(Stores.ROS2_JAZZY)
T = ts.types


def time(sec, nanosec):
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header(sec, nanosec, frame):
    return T["std_msgs/msg/Header"](stamp=time(sec, nanosec), frame_id=frame)


def vec3(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def point(x, y, z):
    return T["geometry_msgs/msg/Point"](x=x, y=y, z=z)


def quat(x, y, z, w):
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def pose(x, y, qz, qw):
    return T["geometry_msgs/msg/Pose"](position=point(x, y, 0.0), orientation=quat(0.0, 0.0, qz, qw))


def color(r, g, b, a):
    return T["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a)


def twist():
    return T["geometry_msgs/msg/Twist"](linear=vec3(0.25, 0.0, 0.0), angular=vec3(0.0, 0.0, -0.125))


def marker(ns, id_, kind, points, colors, text):
    import numpy as np

    return T["visualization_msgs/msg/Marker"](
        header=header(9, 750, "world"),
        ns=ns,
        id=id_,
        type=kind,
        action=0,
        pose=pose(1.0, -1.0, 0.6, 0.8),
        scale=vec3(0.2, 0.2, 0.1),
        color=color(0.25, 0.5, 0.75, 1.0),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        frame_locked=False,
        points=points,
        colors=colors,
        texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](
            header=header(0, 0, ""), format="", data=np.array([], dtype=np.uint8)
        ),
        uv_coordinates=[],
        text=text,
        mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.array([], dtype=np.uint8)),
        mesh_use_embedded_materials=False,
    )


def messages():
    import numpy as np

    cov = np.array([0.5 * i for i in range(36)], dtype=np.float64)
    transform = lambda frame, child, x, y: T["geometry_msgs/msg/TransformStamped"](
        header=header(1, 2, frame),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=vec3(x, y, 0.0), rotation=quat(0.0, 0.0, 0.6, 0.8)),
    )
    return {
        "twist": twist(),
        "twist_stamped": T["geometry_msgs/msg/TwistStamped"](header=header(12, 500000000, "robot_1"), twist=twist()),
        "pose_stamped": T["geometry_msgs/msg/PoseStamped"](header=header(3, 250000000, "world"), pose=pose(1.5, -2.25, 0.6, 0.8)),
        "pose_with_covariance_stamped": T["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=header(7, 1, "robot_0"),
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(0.75, 0.5, 0.28, 0.96), covariance=cov),
        ),
        "tf_message": T["tf2_msgs/msg/TFMessage"](
            transforms=[transform("world", "robot_0", 1.0, 2.0), transform("world", "robot_1", -0.5, 0.25)]
        ),
        "marker_array": T["visualization_msgs/msg/MarkerArray"](
            markers=[
                marker("robots", 1, 3, [], [], "robot_1"),
                marker(
                    "links",
                    0,
                    5,
                    [point(0.0, 0.0, 0.0), point(1.0, 1.0, 0.0)],
                    [color(1.0, 0.0, 0.0, 1.0), color(0.0, 1.0, 0.0, 0.5)],
                    "",
                ),
            ]
        ),
        "clock": T["rosgraph_msgs/msg/Clock"](clock=time(5, 5)),
    }


def main():
    out = {"messages": {}, "hashes": {}}
    for name, msg in messages().items():
        typename = msg.__msgtype__
        out["messages"][name] = {"type": typename, "cdr": ts.serialize_cdr(msg, typename).hex()}
        out["hashes"][typename] = ts.hash_rihs01(typename)
    gid = bytes(range(16))
    att = zext.z_serialize((zext.Int64(1), zext.Int64(1234567890), gid)).to_bytes()
    out["attachment"] = {"sequence_number": 1, "source_timestamp": 1234567890, "source_gid": gid.hex(), "bytes": att.hex()}
    print(json.dumps(out, indent=2, sort_keys=True))


if __name__ == "__main__":
    main()
