#!/usr/bin/env python3
"""Reads a Paddock race.mcap with the `mcap` package and decodes its messages
with two independent ROS 2 CDR decoders (mcap-ros2-support and rosbags).
Prints JSON: message counts per topic, schema names, and the first scan of a
car with the odometry pose logged at the same time."""
import json
import math
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore



class JsonDecoderFactory(McapDecoderFactory):
    """Status and events are JSON channels."""

    def decoder_for(self, message_encoding, schema):
        return (lambda data: json.loads(data)) if message_encoding == "json" else None


path, car = sys.argv[1], sys.argv[2]
store = get_typestore(Stores.ROS2_HUMBLE)
counts, schemas = {}, {}
first_scan = first_odom = None
scan_rosbags = None
grid = None
with open(path, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        schemas[channel.topic] = schema.name if schema else None
        if channel.topic == f"/{car}/scan" and first_scan is None:
            first_scan = {"stamp": [decoded.header.stamp.sec, decoded.header.stamp.nanosec], "ranges": list(decoded.ranges),
                          "angle_min": decoded.angle_min, "angle_increment": decoded.angle_increment}
            # The second decoder, on the raw bytes.
            msg = store.deserialize_cdr(message.data, "sensor_msgs/msg/LaserScan")
            scan_rosbags = [float(x) for x in msg.ranges]
        if channel.topic == f"/{car}/odom" and first_odom is None:
            q = decoded.pose.pose.orientation
            yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            first_odom = {"stamp": [decoded.header.stamp.sec, decoded.header.stamp.nanosec],
                          "pose": [decoded.pose.pose.position.x, decoded.pose.pose.position.y, yaw]}
        if channel.topic == "/map" and grid is None:
            grid = {"width": decoded.info.width, "height": decoded.info.height, "walls": sum(1 for v in decoded.data if v == 100)}
print(json.dumps({"counts": counts, "schemas": schemas, "scan": first_scan, "scan_rosbags": scan_rosbags, "odom": first_odom, "map": grid}))
