#!/usr/bin/env python3
"""A Foxglove WebSocket protocol client (subprotocol foxglove.sdk.v1, the
websocket protocol formerly named foxglove.websocket.v1), written from
the protocol's spec: connects to URL, subscribes to CAR's scan and odometry,
the map, /tf and /footprints, and decodes every message twice: with the
channel's own ros2msg schema (as Foxglove does, by mcap-ros2-support) and
with rosbags' ROS 2 Humble types (the real layouts). Prints JSON: the
channels advertised, a scan and the odometry pose with the same stamp, the
map's size and walls, the footprints and transforms seen.

usage: foxglove_client.py URL CAR TIMEOUT_S"""
import json
import math
import struct
import sys
import time

import websocket
from mcap_ros2._dynamic import generate_dynamic
from rosbags.typesys import Stores, get_typestore

url, car, timeout = sys.argv[1], sys.argv[2], float(sys.argv[3])
store = get_typestore(Stores.ROS2_HUMBLE)
deadline = time.time() + timeout
ws = None
while ws is None:
    try:
        ws = websocket.create_connection(url, subprotocols=["foxglove.sdk.v1"], timeout=2)
    except OSError:
        if time.time() > deadline:
            raise
        time.sleep(0.2)
ws.settimeout(1.0)

# The car's scan, every car's odometry (the other cars are in the scan).
wanted = {f"/{car}/scan", "/map", "/tf", "/footprints"}
channels = {}  # id -> advertised channel
subs = {}  # subscription id -> channel
decoders = {}
scans, odoms = {}, {}
out = {"channels": {}, "server": None, "map": None, "footprints": None, "tf_frames": None,
       "subprotocol": ws.getsubprotocol()}
next_sub = 1


def decode(ch, data):
    """Both decoders on one message; they must agree on what we read."""
    name = ch["schemaName"]
    if name not in decoders:
        decoders[name] = generate_dynamic(name, ch["schema"])[name]
    return decoders[name](data), store.deserialize_cdr(data, name)


def n_cars():
    return sum(1 for t in out["channels"] if t.endswith("/odom"))


def yaw_of(q):
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


pair = None
while time.time() < deadline and (pair is None or out["map"] is None or out["footprints"] is None):
    try:
        msg = ws.recv()
    except websocket.WebSocketTimeoutException:
        continue
    if isinstance(msg, str):
        m = json.loads(msg)
        if m["op"] == "serverInfo":
            out["server"] = {"name": m["name"], "capabilities": m["capabilities"]}
        elif m["op"] == "advertise":
            new = []
            for ch in m["channels"]:
                channels[ch["id"]] = ch
                out["channels"][ch["topic"]] = [ch["encoding"], ch["schemaName"], ch["schemaEncoding"]]
                if ch["topic"] in wanted or ch["topic"].endswith("/odom"):
                    new.append({"id": next_sub, "channelId": ch["id"]})
                    subs[next_sub] = ch
                    next_sub += 1
            if new:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
        continue
    if msg[0] != 0x01:  # 0x01 message data; 0x02 time
        continue
    sub_id, log_time = struct.unpack_from("<IQ", msg, 1)

    data = msg[13:]
    ch = subs.get(sub_id)
    if ch is None:
        continue
    a, b = decode(ch, data)
    topic = ch["topic"]
    if topic.endswith("/scan"):
        stamp = (a.header.stamp.sec, a.header.stamp.nanosec)
        assert [float(x) for x in a.ranges] == [float(x) for x in b.ranges], "decoders disagree on a scan"
        scans[stamp] = {"stamp": list(stamp), "log_time": log_time, "ranges": [float(x) for x in a.ranges]}
    elif topic.endswith("/odom"):
        stamp = (a.header.stamp.sec, a.header.stamp.nanosec)
        p = a.pose.pose
        assert p.position.x == b.pose.pose.position.x
        odoms.setdefault(stamp, {})[a.child_frame_id] = [p.position.x, p.position.y, yaw_of(p.orientation)]
    elif topic == "/map":
        assert list(a.data) == [int(x) for x in b.data], "decoders disagree on the map"
        out["map"] = {"width": a.info.width, "height": a.info.height, "cells": len(a.data),
                      "walls": sum(1 for v in a.data if v == 100), "frame": a.header.frame_id}
    elif topic == "/footprints":
        assert len(a.markers) == len(b.markers)
        out["footprints"] = [{"ns": m.ns, "type": m.type, "text": m.text, "points": len(m.points),
                              "text_rosbags": bm.text, "points_rosbags": len(bm.points)}
                             for m, bm in zip(a.markers, b.markers)]
    elif topic == "/tf":
        out["tf_frames"] = sorted([t.header.frame_id, t.child_frame_id] for t in b.transforms)
    # A scan with every car's odometry at its stamp.
    both = [s for s in scans if len(odoms.get(s, {})) == n_cars() and car in odoms[s]]
    if both and pair is None:
        s = max(both)
        pair = (scans[s], odoms[s][car], [p for c, p in sorted(odoms[s].items()) if c != car])
out["scan"], out["pose"], out["others"] = (pair if pair else (None, None, None))
out["scans"], out["odoms"] = len(scans), len(odoms)
print(json.dumps(out))
