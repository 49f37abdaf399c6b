#!/usr/bin/env python3
"""The paper's Follow-the-Gap as a Paddock agent in Python.

Everything it needs is in docs/protocol.md: a Zenoh session, the CDR layout of
sensor_msgs/msg/LaserScan and ackermann_msgs/msg/AckermannDriveStamped, and
the key expressions. Run it against `paddock race --agents external` or
`paddock arena`:

    pip install eclipse-zenoh numpy
    python3 examples/python/ftg_agent.py --race paddock --car car1 --connect tcp/127.0.0.1:7447

A league team joins every race it is in, one after another, with the client
config its organiser handed it (`paddock teams add`, docs/teams.md):

    python3 examples/python/ftg_agent.py --team blue --credentials blue.json5 --follow-league
"""
import argparse
import json
import math
import struct
import sys
import threading

import numpy as np
import zenoh


def align(off, n):
    # CDR aligns each field to its size, counted from after the 4-byte header.
    return off + (-(off - 4)) % n


def decode_header(buf):
    """(sec, nanosec, frame_id, offset after the header)."""
    if len(buf) < 16 or buf[0:2] != b"\x00\x01":
        raise ValueError("not little-endian CDR")
    sec, nanosec, n = struct.unpack_from("<iII", buf, 4)
    frame = buf[16:16 + n - 1].decode()
    return sec, nanosec, frame, 16 + n


def decode_scan(buf):
    sec, nanosec, _, off = decode_header(buf)
    off = align(off, 4)
    off += 7 * 4  # angle_min .. range_max
    (count,) = struct.unpack_from("<I", buf, off)
    ranges = np.frombuffer(buf, dtype="<f4", count=count, offset=off + 4)
    return sec, nanosec, ranges


def encode_drive(sec, nanosec, frame, steer, speed):
    name = frame.encode() + b"\x00"
    out = bytearray(b"\x00\x01\x00\x00")
    out += struct.pack("<iII", sec, nanosec, len(name)) + name
    out += b"\x00" * ((-(len(out) - 4)) % 4)
    out += struct.pack("<5f", steer, 0.0, speed, 0.0, 0.0)
    return bytes(out)


def ftg(ranges):
    """The published node's FTG, step for step (see agents/src/ftg.rs)."""
    r = np.nan_to_num(np.asarray(ranges, dtype=np.float64), nan=0.0, posinf=6.0)
    r = np.clip(r, 0.0, 6.0)[135:945]
    r = np.clip(np.convolve(r, np.ones(3), "same") / 3.0, 0.0, 6.0)
    closest = int(np.argmin(r))
    r[max(0, closest - 30):closest + 30] = 0.0
    best_len, start, end, run = 0, 0, 0, None
    for i, v in enumerate(np.append(r, 0.0)):
        if v > 0.0 and run is None:
            run = i
        elif v <= 0.0 and run is not None:
            if i - run > best_len:
                best_len, start, end = i - run, run, i
            run = None
    if end - start < 400:
        best = start + (end - start) // 2
    else:
        best = start + int(np.argmax(np.convolve(r[start:end], np.ones(400), "same") / 400.0))
    steer = float(np.clip((best - 405) * (2 * math.pi / 1080) / 2, -0.6981, 0.6981))
    a = abs(steer)
    speed = 1.5 if a > math.radians(10) else 3.0 if a > math.radians(5) else 5.0
    return steer, speed


def drive_race(session, race, car):
    """Drives `car` in `race` until the race ends for it; returns the ticks."""
    base = f"paddock/{race}/{car}"
    drive = session.declare_publisher(
        base + "/drive",
        encoding=zenoh.Encoding.APPLICATION_CDR.with_schema("ackermann_msgs/msg/AckermannDriveStamped"),
        congestion_control=zenoh.CongestionControl.BLOCK,
        express=True,
    )
    done = threading.Event()
    ticks = [0]
    why = ["timeout"]
    seen = [0.0]  # the latest scan's stamp (sim s)

    def on_scan(sample):
        try:
            sec, nanosec, ranges = decode_scan(bytes(sample.payload.to_bytes()))
        except (ValueError, struct.error):
            return
        steer, speed = ftg(ranges)
        drive.put(encode_drive(sec, nanosec, car, steer, speed))
        ticks[0] += 1
        seen[0] = max(seen[0], sec + nanosec * 1e-9)

    def on_event(sample):
        try:
            ev = json.loads(bytes(sample.payload.to_bytes()))
        except ValueError:
            return
        if ev.get("event") == "end" or (ev.get("event") in ("finish", "retire") and ev.get("car") == car):
            # The arena stamps these at or after the car's last scan: one
            # stamped earlier (0.05 s of slack, as agents::runtime's STALE_S)
            # is from an earlier race of this name, or not the arena's
            # (access control keeps others off this key).
            t = ev.get("time")
            if not isinstance(t, (int, float)) or t + 0.05 < seen[0]:
                print(f"{car}: ignored an event stamped before the latest scan ({seen[0]:.2f} s): {ev}",
                      file=sys.stderr)
                return
            if not done.is_set():
                why[0] = ev.get("event") + (f" ({ev['reason']})" if ev.get("reason") else "")
            done.set()

    def on_arena(sample):
        if sample.kind == zenoh.SampleKind.DELETE:
            if not done.is_set():
                why[0] = "the arena is gone"
            done.set()

    scans = session.declare_subscriber(base + "/scan", on_scan)
    events = session.declare_subscriber(f"paddock/{race}/events", on_event)
    arena = session.liveliness().declare_subscriber(f"paddock/{race}/arena", on_arena)
    token = session.liveliness().declare_token(base + "/agent")
    done.wait(timeout=600)
    for x in (token, arena, events, scans, drive):
        x.undeclare()
    print(f"{car} in {race}: {why[0]} after {ticks[0]} ticks", file=sys.stderr)
    return ticks[0]


def follow_league(session, team):
    """Joins every race the league server announces with the team's car, one
    after another, until it announces the end."""
    announcements = session.declare_subscriber("paddock/league/next")
    raced = set()
    while True:
        sample = announcements.recv()
        try:
            a = json.loads(bytes(sample.payload.to_bytes()))
        except ValueError:
            continue
        if a.get("done"):
            return
        car = next((c["car"] for c in a.get("cars", []) if c.get("team") == team), None)
        # A race handed out again has the same name and a new deadline.
        start = (a["race"], a.get("start_deadline_unix_s"))
        if car is None or start in raced:
            continue
        raced.add(start)
        print(f"league {a['league']}: race {a['race']} ({a['index']} of {a['races']}) as {car}", file=sys.stderr)
        ticks = drive_race(session, a["race"], car)
        print(json.dumps({"race": a["race"], "ticks": ticks}), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--race", default="paddock")
    ap.add_argument("--car")
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--team", help="a league team: its car is named after it")
    ap.add_argument("--credentials", help="the team's Zenoh client config (paddock teams add)")
    ap.add_argument("--follow-league", action="store_true",
                    help="join every race of the team, as the league server announces them")
    args = ap.parse_args()
    if args.follow_league and not args.team:
        ap.error("--follow-league needs --team")
    car = args.car or args.team
    if not car:
        ap.error("--car (or --team) is required")

    if args.credentials:
        conf = zenoh.Config.from_file(args.credentials)
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    session = zenoh.open(conf)
    if args.follow_league:
        follow_league(session, args.team)
    else:
        print(json.dumps({"ticks": drive_race(session, args.race, car)}))
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
