"""Read a (possibly torn) MCAP file record by record with the MCAP project's
own reader, decode every message with mcap-ros2-support, and print a JSON
summary for the Rust test that called it.

A file cut by SIGKILL ends inside a chunk: the stream reader raises there.
Everything before that point must read and decode; the summary says where it
stopped and why.
"""

import json
import sys

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory


def main(path):
    factory = DecoderFactory()
    schemas, channels, decoders = {}, {}, {}
    topics = {}
    out = {
        "messages": 0,
        "decode_errors": [],
        "first_ns": None,
        "last_ns": None,
        "metadata": [],
        "attachments": [],
        "logs": [],
        "stopped_by": None,
        "sample": {},
        "images": [],
    }
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    out["metadata"].append({"name": rec.name, "keys": sorted(rec.metadata)})
                    if rec.name == "settings":
                        out["sample"]["settings"] = rec.metadata
                elif isinstance(rec, Attachment):
                    out["attachments"].append({"name": rec.name, "bytes": len(rec.data)})
                elif isinstance(rec, Message):
                    ch = channels[rec.channel_id]
                    schema = schemas[ch.schema_id]
                    dec = decoders.get(ch.id)
                    if dec is None:
                        dec = factory.decoder_for(ch.message_encoding, schema)
                        decoders[ch.id] = dec
                    try:
                        msg = dec(rec.data)
                    except Exception as e:  # noqa: BLE001 - reported, not hidden
                        out["decode_errors"].append(f"{ch.topic}: {e!r}")
                        continue
                    out["messages"] += 1
                    topics[ch.topic] = topics.get(ch.topic, 0) + 1
                    if out["first_ns"] is None:
                        out["first_ns"] = rec.log_time
                    out["last_ns"] = rec.log_time
                    if ch.topic == "/arm/joint_states":
                        out["sample"]["joint_states"] = {
                            "name": list(msg.name),
                            "position": list(msg.position),
                            "velocity": list(msg.velocity),
                            "effort": list(msg.effort),
                            "frame_id": msg.header.frame_id,
                        }
                    elif ch.topic == "/vehicle/imu":
                        a = msg.linear_acceleration
                        out["sample"]["imu_acc"] = [a.x, a.y, a.z]
                    elif ch.topic == "/arm/force/clamped":
                        fo = msg.wrench.force
                        out["sample"]["clamped"] = [fo.x, fo.y, fo.z]
                    elif ch.topic == "/vehicle/cmd":
                        out["sample"]["cmd"] = [msg.drive.speed, msg.drive.steering_angle]
                    elif ch.topic == "/vehicle/range/0":
                        out["sample"]["range0"] = msg.range
                    elif ch.topic == "/arm/grip":
                        out["sample"]["grip"] = msg.state
                    elif ch.topic == "/camera/image_raw/compressed":
                        data = bytes(msg.data)
                        out["images"].append({
                            "stamp_ns": msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                            "log_ns": rec.log_time,
                            "publish_ns": rec.publish_time,
                            "format": msg.format,
                            "frame_id": msg.header.frame_id,
                            "bytes": len(data),
                            "jpeg_hex": data.hex() if len(out["images"]) < 3 else None,
                            "soi_eoi": data[:2] == b"\xff\xd8" and data[-2:] == b"\xff\xd9",
                        })
                    elif ch.topic == "/vehicle/scan":
                        out["sample"]["scan"] = {
                            "ranges": len(msg.ranges),
                            "angle_min": msg.angle_min,
                            "angle_increment": msg.angle_increment,
                            "range_max": msg.range_max,
                            "frame_id": msg.header.frame_id,
                            "publish_ns": rec.publish_time,
                            "log_ns": rec.log_time,
                        }
                    elif ch.topic == "/rosout":
                        out["logs"].append([msg.level, msg.msg])
        except Exception as e:  # noqa: BLE001 - a torn tail ends the stream
            out["stopped_by"] = f"{type(e).__name__}: {e}"
    out["topics"] = topics
    out["schemas"] = sorted({s.name for s in schemas.values()})
    out["schema_encodings"] = sorted({s.encoding for s in schemas.values()})
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
