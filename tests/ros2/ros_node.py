#!/usr/bin/env python3
"""A ROS 2 node as rmw_zenoh makes one, written from rmw_zenoh's rules with the
official Zenoh client and rosbags (its Jazzy typestore for CDR and type hashes):
independent of formation's own encoders. Two verbs, each printing one JSON line.

    ros_node.py watch ENDPOINT --topic /robot_1/command --count 50 [--timeout 60] [--idle 3]
        Reads the ROS graph as `ros2 node list` and `ros2 topic list` do (the
        liveliness tokens under @ros2_lv/<domain>), and echoes --topic as
        `ros2 topic echo` would: decodes each sample with rosbags, refuses one
        without an rmw_zenoh attachment. Prints `ready` once subscribed, then
        the nodes, the topics with their types, and the samples.

    ros_node.py drive ENDPOINT --topic /leader/cmd_vel --type geometry_msgs/msg/Twist
                      --v 0.2 --w -0.1 --seconds 6 [--bare-every 10]
        Publishes --type on --topic at 20 Hz as a teleop node would (node and
        publisher tokens, the attachment), every --bare-every-th without one.
"""

import argparse
import json
import sys
import threading
import time

import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
ADMIN = "@ros2_lv"


def dds(ros_type):
    path, name = ros_type.rsplit("/", 1)
    return f"{path.replace('/', '::')}::dds_::{name}_"


def data_key(domain, topic, ros_type):
    return f"{domain}/{topic.lstrip('/')}/{dds(ros_type)}/{TS.hash_rihs01(ros_type)}"


def unmangle(part):
    return "" if part == "%" else part.replace("%", "/")


def parse_token(key):
    """What rmw_zenoh's graph cache reads of a token, or None."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN:
        return None
    ns = unmangle(parts[7]) or "/"
    entity = {"domain": int(parts[1]), "kind": parts[5], "namespace": ns, "node": unmangle(parts[8])}
    if parts[5] != "NN":
        if len(parts) < 13:
            return None
        path, name = parts[10].split("::dds_::")
        entity.update(
            topic=unmangle(parts[9]),
            type=f"{path.replace('::', '/')}/{name.rstrip('_')}",
            hash=parts[11],
            qos=parts[12],
        )
    return entity


def open_session(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def node_token(session, domain, name):
    return f"{ADMIN}/{domain}/{session.zid()}/0/0/NN/%/%/{name}"


def watch(args):
    lock = threading.Lock()
    tokens = {}  # every entity seen while watching: the fleet may leave before the end
    samples = []
    refused = {"no_attachment": 0, "bad_attachment": 0}
    done = threading.Event()
    last = [None]  # when the last sample came

    def on_token(sample):
        entity = parse_token(str(sample.key_expr))
        if entity is None:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                tokens[str(sample.key_expr)] = entity

    def on_data(sample):
        with lock:
            if sample.attachment is None:
                refused["no_attachment"] += 1
                return
            try:
                seq, stamp, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], sample.attachment)
            except Exception:
                refused["bad_attachment"] += 1
                return
            if len(gid) != 16:
                refused["bad_attachment"] += 1
                return
            msg = TS.deserialize_cdr(sample.payload.to_bytes(), args.type)
            samples.append({"seq": seq, "source_ns": stamp, "gid": gid.hex(), "msg": as_json(msg)})
            last[0] = time.time()
            if len(samples) >= args.count:
                done.set()

    with open_session(args.endpoint) as s:
        s.liveliness().declare_subscriber(f"{ADMIN}/{args.domain}/**", on_token, history=True)
        node = s.liveliness().declare_token(node_token(s, args.domain, "ros2_echo"))
        sub_token = s.liveliness().declare_token(
            f"{ADMIN}/{args.domain}/{s.zid()}/0/1/MS/%/%/ros2_echo/{args.topic.replace('/', '%')}/"
            f"{dds(args.type)}/{TS.hash_rihs01(args.type)}/::,10:,:,:,,"
        )
        s.declare_subscriber(data_key(args.domain, args.topic, args.type), on_data)
        print("ready", flush=True)
        start = time.time()
        while not done.wait(0.1) and time.time() - start < args.timeout:
            with lock:
                quiet = last[0] is not None and time.time() - last[0] > args.idle
            if quiet:
                break
        with lock:
            entities = list(tokens.values())
            out = {
                "nodes": sorted({f"{e['namespace'].rstrip('/')}/{e['node']}" for e in entities if e["kind"] == "NN"}),
                "topics": topic_list(entities),
                "samples": list(samples),
                "refused": dict(refused),
            }
        node.undeclare()
        sub_token.undeclare()
    print(json.dumps(out))
    return 0 if out["samples"] and (args.idle < 1e9 or len(out["samples"]) >= args.count) else 1


def topic_list(entities):
    """`ros2 topic list -t`: every topic with a publisher or subscription, and its types."""
    topics = {}
    for e in entities:
        if e["kind"] in ("MP", "MS"):
            topics.setdefault(e["topic"], set()).add(e["type"])
    return {t: sorted(types) for t, types in sorted(topics.items())}


def as_json(msg):
    """A rosbags message as plain JSON values."""
    if hasattr(msg, "__dataclass_fields__"):
        return {k: as_json(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(msg, (list, tuple)):
        return [as_json(x) for x in msg]
    if hasattr(msg, "tolist"):
        return msg.tolist()
    return msg


def drive(args):
    T = TS.types
    vec = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](linear=vec(x=args.v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=args.w))
    with open_session(args.endpoint) as s:
        node = s.liveliness().declare_token(node_token(s, args.domain, "teleop"))
        pub_token = s.liveliness().declare_token(
            f"{ADMIN}/{args.domain}/{s.zid()}/0/1/MP/%/%/teleop/{args.topic.replace('/', '%')}/"
            f"{dds(args.type)}/{TS.hash_rihs01(args.type)}/::,10:,:,:,,"
        )
        pub = s.declare_publisher(data_key(args.domain, args.topic, args.type))
        gid = bytes(range(16))
        start = time.time()
        seq = 0
        sent = {"with_attachment": 0, "bare": 0}
        while time.time() - start < args.seconds:
            now = time.time_ns()
            if args.type.endswith("TwistStamped"):
                stamp = T["builtin_interfaces/msg/Time"](sec=now // 10**9, nanosec=now % 10**9)
                msg = T["geometry_msgs/msg/TwistStamped"](
                    header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="robot_0"), twist=twist
                )
            else:
                msg = twist
            payload = bytes(TS.serialize_cdr(msg, args.type))
            if args.bare_every and (sent["bare"] + sent["with_attachment"]) % args.bare_every == 0:
                pub.put(payload)
                sent["bare"] += 1
            else:
                seq += 1
                att = zext.z_serialize((zext.Int64(seq), zext.Int64(now), gid))
                pub.put(payload, attachment=att)
                sent["with_attachment"] += 1
            time.sleep(0.05)
        pub_token.undeclare()
        node.undeclare()
    print(json.dumps(sent))
    return 0


def main():
    p = argparse.ArgumentParser()
    p.add_argument("verb", choices=["watch", "drive"])
    p.add_argument("endpoint")
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--topic", required=True)
    p.add_argument("--type", default="geometry_msgs/msg/TwistStamped")
    p.add_argument("--count", type=int, default=20)
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--idle", type=float, default=1e9, help="end this long after the last sample")
    p.add_argument("--v", type=float, default=0.0)
    p.add_argument("--w", type=float, default=0.0)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--bare-every", type=int, default=0, help="every Nth sample without an attachment")
    args = p.parse_args()
    return watch(args) if args.verb == "watch" else drive(args)


if __name__ == "__main__":
    sys.exit(main())
