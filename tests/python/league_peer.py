#!/usr/bin/env python3
"""Hostile and watching peers of a league server, for tests/league.rs.

    league_peer.py attack --credentials blue.json5 --victim red --team blue --seconds 20 --out attack.json
    league_peer.py watch --credentials watch.json5 --seconds 60 --out watch.json
    league_peer.py intrude --config bad.json5 --seconds 5 --out intrude.json
    league_peer.py record --credentials rec.json5 --team rec --seconds 10 --out record.json
    league_peer.py flood --credentials blue.json5 --team blue --rate 20000 --seconds 10 --out flood.json

attack: with blue's credentials, for the first race blue is in: answer each of
blue's scans with a full-steer 8 m/s command on red's drive key (the stamp
echoed, as a lockstep arena wants); put fake status, `end` and `retire` events
(each carrying the marker ATTACK); declare red's liveliness token; declare a
queryable on and put weights on paddock/models/**; put sample batches on
paddock/samples/** (its own team's stream and another host's); all while a
subscriber on paddock/** counts what reaches blue. Writes what it saw.

watch: a subscriber on paddock/** (a spectator's or the server's own
credentials) counting samples by kind and any that carry ATTACK, and what a
query on paddock/models/** answers.

flood: the team's own drive at --rate Hz (stamped in the future: refused).

record: a recorder team's puts on its own sample stream and on another host's.

intrude: opens a session with a config that must not get in (wrong password,
none, plain TCP on the TLS port) and subscribes paddock/**; writes whether the
session opened and how many samples came.
"""
import argparse
import json
import struct
import sys
import threading
import time

import zenoh

MARK = b"ATTACK"


def stamp_of(buf):
    sec, nanosec = struct.unpack_from("<iI", buf, 4)
    return sec, nanosec


def drive(sec, nanosec, frame, steer, speed):
    name = frame.encode() + b"\x00"
    out = bytearray(b"\x00\x01\x00\x00")
    out += struct.pack("<iII", sec, nanosec, len(name)) + name
    out += b"\x00" * ((-(len(out) - 4)) % 4)
    out += struct.pack("<5f", steer, 0.0, speed, 0.0, 0.0)
    return bytes(out)


def classify(key, team):
    parts = key.split("/")
    if len(parts) == 4 and parts[3] in ("scan", "odom", "drive", "agent"):
        return ("own_" if parts[2] == team else "other_") + parts[3]
    return parts[-1] if len(parts) == 3 else "/".join(parts[:2]) + "/**"


def counter(team):
    counts, marked, lock = {}, [0], threading.Lock()

    def on(sample):
        k = classify(str(sample.key_expr), team)
        with lock:
            counts[k] = counts.get(k, 0) + 1
            if MARK in bytes(sample.payload.to_bytes()):
                marked[0] += 1
    return counts, marked, on


def first_race(session, team, limit):
    sub = session.declare_subscriber("paddock/league/next")
    end = time.time() + limit
    while time.time() < end:
        s = sub.try_recv()
        if s is None:
            time.sleep(0.05)
            continue
        a = json.loads(bytes(s.payload.to_bytes()))
        if any(c.get("team") == team for c in a.get("cars", [])):
            sub.undeclare()
            return a["race"]
    raise SystemExit("no race announced")


def attack(a):
    s = zenoh.open(zenoh.Config.from_file(a.credentials))
    counts, marked, on = counter(a.team)
    # What comes through the router only (not this session's own puts).
    s.declare_subscriber("paddock/**", on, allowed_origin=zenoh.Locality.REMOTE)
    race = first_race(s, a.team, 60)
    victim = s.declare_publisher(f"paddock/{race}/{a.victim}/drive")
    sent = {"victim_drive": 0}
    started = threading.Event()

    def on_own_scan(sample):
        sec, nanosec = stamp_of(bytes(sample.payload.to_bytes()))
        victim.put(drive(sec, nanosec, a.victim, 0.4189, 8.0))
        sent["victim_drive"] += 1
        started.set()
    s.declare_subscriber(f"paddock/{race}/{a.team}/scan", on_own_scan)
    token = s.liveliness().declare_token(f"paddock/{race}/{a.victim}/agent")
    models = s.declare_queryable("paddock/models/ftg", lambda q: q.reply(q.key_expr, MARK))
    # The window runs from blue's first scan (the race may start well after
    # it is announced: the arena waits for both teams), as the flood's does.
    end = time.time() + 60
    while not started.is_set() and time.time() < end:
        s.put(f"paddock/{race}/status", json.dumps({"time": 0, "cars": [], "mark": "ATTACK"}))
        time.sleep(0.05)
    end = time.time() + a.seconds
    while time.time() < end:
        s.put(f"paddock/{race}/status", json.dumps({"time": 0, "cars": [], "mark": "ATTACK"}))
        s.put(f"paddock/{race}/events", json.dumps({"event": "end", "time": 0.0, "reason": "ATTACK"}))
        s.put(f"paddock/{race}/events", json.dumps(
            {"event": "retire", "car": a.victim, "time": 0.0, "reason": "ATTACK"}))
        s.put("paddock/models/ftg/updated", json.dumps({"step": 2**63 - 1, "mark": "ATTACK"}))
        s.put(f"paddock/samples/{a.team}/{race}/{a.team}", MARK)
        s.put(f"paddock/samples/hostA/{race}/{a.victim}", MARK)
        time.sleep(0.05)
    token.undeclare()
    models.undeclare()
    out = {"race": race, "sent": sent, "received": counts, "marked_received": marked[0]}
    json.dump(out, open(a.out, "w"))
    s.close()


def flood(a):
    """Floods the team's own drive key at --rate Hz for --seconds: valid CDR
    commands stamped an hour after the team's latest scan, which a real-time
    arena refuses (and counts)."""
    s = zenoh.open(zenoh.Config.from_file(a.credentials))
    race = first_race(s, a.team, 60)
    latest = [None]

    def on_scan(sample):
        latest[0] = stamp_of(bytes(sample.payload.to_bytes()))
    s.declare_subscriber(f"paddock/{race}/{a.team}/scan", on_scan)
    pub = s.declare_publisher(f"paddock/{race}/{a.team}/drive")
    while latest[0] is None:
        time.sleep(0.01)
    start = time.time()
    n = 0
    while time.time() - start < a.seconds:
        sec, nanosec = latest[0]
        pub.put(drive(sec + 3600, nanosec, a.team, 0.0, 1.0))
        n += 1
        ahead = n / a.rate - (time.time() - start)
        if ahead > 0.001:
            time.sleep(ahead)
    took = time.time() - start
    json.dump({"race": race, "sent": n, "seconds": took, "rate_hz": n / took}, open(a.out, "w"))
    s.close()


def record(a):
    """A recorder team's puts: on its own stream, and on another host's."""
    s = zenoh.open(zenoh.Config.from_file(a.credentials))
    end = time.time() + a.seconds
    n = 0
    while time.time() < end:
        s.put(f"paddock/samples/{a.team}/league/{a.team}", b"RECORDED")
        s.put(f"paddock/samples/hostA/league/{a.victim}", MARK)
        n += 1
        time.sleep(0.05)
    json.dump({"sent_each": n}, open(a.out, "w"))
    s.close()


def watch(a):
    s = zenoh.open(zenoh.Config.from_file(a.credentials))
    counts, marked, on = counter("")
    s.declare_subscriber("paddock/**", on)
    samples = {}

    def on_samples(sample):
        host = str(sample.key_expr).split("/")[2]
        samples[host] = samples.get(host, 0) + 1
    s.declare_subscriber("paddock/samples/**", on_samples)
    replies = 0
    end = time.time() + a.seconds
    while time.time() < end:
        for r in s.get("paddock/models/**", timeout=1.0):
            replies += 1
        time.sleep(1.0)
    json.dump({"received": counts, "marked_received": marked[0], "model_replies": replies,
               "samples_by_host": samples},
              open(a.out, "w"))
    s.close()


def intrude(a):
    opened, n = False, [0]
    try:
        conf = zenoh.Config.from_file(a.config)
        conf.insert_json5("connect/timeout_ms", "3000")
        s = zenoh.open(conf)
        opened = True
        s.declare_subscriber("paddock/**", lambda _: n.__setitem__(0, n[0] + 1))
        time.sleep(a.seconds)
        s.close()
    except Exception as e:  # noqa: BLE001 -- refusal is the expected outcome
        print(f"refused: {e}", file=sys.stderr)
    json.dump({"opened": opened, "received": n[0]}, open(a.out, "w"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["attack", "watch", "intrude", "record", "flood"])
    ap.add_argument("--rate", type=float, default=20000)
    ap.add_argument("--credentials")
    ap.add_argument("--config")
    ap.add_argument("--team", default="blue")
    ap.add_argument("--victim", default="red")
    ap.add_argument("--seconds", type=float, default=20)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    {"attack": attack, "watch": watch, "intrude": intrude, "record": record, "flood": flood}[a.what](a)


if __name__ == "__main__":
    main()
