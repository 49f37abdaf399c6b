#!/usr/bin/env python3
"""Recording driving samples from Python: publishes paddock_msgs/msg/SampleBatch
batches to a `paddock trainer` and resends until the trainer acknowledges them.

Everything is in docs/protocol.md ("Samples"): the CDR layout (columns, a
CRC-32 at the end), the key `paddock/samples/<host>/<race>/<car>`, and the
trainer's queryable `paddock/trainer/acks/<host>/<race>/<car>`, whose JSON
reply lists the sequence ranges it holds.

    pip install eclipse-zenoh numpy
    paddock trainer --model pinp --listen tcp/127.0.0.1:7447 --out runs/trainer &
    python3 examples/python/record_samples.py --connect tcp/127.0.0.1:7447 --stream pyhost/race1/car1 --samples 500

Here the samples are synthetic (a car on a straight); a real recorder fills
them from its scans, odometry and commands the same way.
"""
import argparse
import json
import math
import struct
import sys
import time
import zlib

import numpy as np
import zenoh


# Resend a batch the trainer has not acknowledged this long after sending it
# (as the Rust recorder does).
RESEND_AFTER = 2.0


class Cdr:
    """Little-endian CDR writer: fields aligned to their size after the 4-byte header."""

    def __init__(self):
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def align(self, n):
        self.buf += b"\x00" * ((-(len(self.buf) - 4)) % n)

    def u32(self, v):
        self.align(4)
        self.buf += struct.pack("<I", v)

    def u64(self, v):
        self.align(8)
        self.buf += struct.pack("<Q", v)

    def string(self, s):
        b = s.encode()
        self.u32(len(b) + 1)
        self.buf += b + b"\x00"

    def u64_seq(self, a):
        self.u32(len(a))
        if len(a):
            self.align(8)
            self.buf += np.asarray(a, dtype="<u8").tobytes()

    def f32_seq(self, a):
        self.u32(len(a))
        self.buf += np.asarray(a, dtype="<f4").tobytes()

    def checksum(self):
        self.align(4)
        self.buf += struct.pack("<I", zlib.crc32(bytes(self.buf)))


def encode_batch(stream, first_seq, rows, bins, preprocess="paper"):
    """rows: dicts with stamp_ns, distances (bins floats), v, omega, phi_star,
    d_star, ftg_steer, steer, speed."""
    w = Cdr()
    w.string(stream)
    w.string(preprocess)
    w.u32(bins)
    w.u64(first_seq)
    w.u64_seq([r["stamp_ns"] for r in rows])
    for f in ["v", "omega", "phi_star", "d_star", "ftg_steer", "steer", "speed"]:
        w.f32_seq([r[f] for r in rows])
    w.f32_seq(np.concatenate([np.asarray(r["distances"], dtype=np.float32) for r in rows]))
    w.checksum()
    return bytes(w.buf)


def synthetic_row(seq, bins):
    t = seq * 0.01
    angles = np.linspace(-1.77, 1.77, bins)
    d = np.clip(1.1 / np.maximum(np.abs(np.sin(angles)), 0.2) / 6.0, 0, 1)
    steer = 0.05 * math.sin(t)
    return dict(stamp_ns=seq * 10_000_000, distances=d, v=3.0, omega=0.1 * math.sin(t),
                phi_star=float(angles[int(np.argmax(d))]), d_star=float(d.max()),
                ftg_steer=steer, steer=steer, speed=3.0)


def query_acks(session, stream):
    """The trainer's acknowledgements of a stream, or None if none answered."""
    for reply in session.get(f"paddock/trainer/acks/{stream}", timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


def covered(acks, lo, hi):
    return any(r[0] <= lo and hi <= r[1] for r in acks.get("ranges", []))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--stream", required=True, help="<host>/<race>/<car>")
    ap.add_argument("--samples", type=int, default=500)
    ap.add_argument("--batch", type=int, default=50)
    ap.add_argument("--bins", type=int, default=256)
    ap.add_argument("--timeout", type=float, default=20.0)
    a = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    # Blocking congestion control: this script has no control loop to keep
    # on time (an agent's recorder drops instead, and resends what is not
    # acknowledged; a resumed trainer acknowledges what it holds at once).
    pub = session.declare_publisher(f"paddock/samples/{a.stream}",
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    # Wait for the trainer to answer (samples published before it subscribes
    # would only come back as resends).
    deadline = time.time() + a.timeout
    while query_acks(session, a.stream) is None and time.time() < deadline:
        time.sleep(0.2)
    # ... and until this publisher has a matching subscriber: a put before
    # Zenoh knows the trainer's subscription goes nowhere.
    while not pub.matching_status.matching and time.time() < deadline:
        time.sleep(0.05)
    pending = {}  # first_seq -> (end, bytes, last sent)
    for first in range(0, a.samples, a.batch):
        end = min(first + a.batch, a.samples)
        rows = [synthetic_row(s, a.bins) for s in range(first, end)]
        data = encode_batch(a.stream, first, rows, a.bins)
        pub.put(data)
        pending[first] = (end, data, time.time())
    deadline = time.time() + a.timeout
    acked, resent = 0, 0
    while pending and time.time() < deadline:
        time.sleep(0.5)
        acks = query_acks(session, a.stream)
        if acks is None:
            continue
        for first in list(pending):
            end, data, sent_at = pending[first]
            if covered(acks, first, end):
                acked += end - first
                del pending[first]
            elif time.time() - sent_at >= RESEND_AFTER:
                pub.put(data)
                pending[first] = (end, data, time.time())
                resent += 1
    print(json.dumps({"stream": a.stream, "sent": a.samples, "acked": acked, "resent_batches": resent}))
    session.close()
    return 0 if not pending else 1


if __name__ == "__main__":
    sys.exit(main())
