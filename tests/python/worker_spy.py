#!/usr/bin/env python3
"""A worker spying on another worker's races with remote teams, for
tests/workers.rs.

    worker_spy.py --credentials wb.json5 --victim wa --seconds 60 --out spy.json

With its own (valid) worker credentials, for --seconds: follows the
coordinator's announcements (paddock/league/next, which every team may
read); for each race announced on the victim (key name `<race>.<victim>`)
it subscribes to everything under paddock/<race>.<victim>/ and, 50 times a
second, puts a full-lock drive for every car of the grid (and one more
stamped like each scan it receives, which would be accepted in lockstep).
Counts what reaches it under those keys, apart from the status and events
and the arena's token every team may read. Writes the counts.
"""
import argparse
import json
import os
import sys
import threading
import time

import zenoh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from league_peer import drive, stamp_of  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--credentials", required=True)
    p.add_argument("--victim", required=True)
    p.add_argument("--seconds", type=float, default=60)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    s = zenoh.open(zenoh.Config.from_file(a.credentials))
    lock = threading.Lock()
    counts = {"received": 0, "drives_sent": 0, "stamped_drives_sent": 0}
    races, tokens = {}, {}
    keys = set()

    def on_sample(sample):
        key = str(sample.key_expr)
        parts = key.split("/")
        if len(parts) < 3 or not parts[1].endswith("." + a.victim):
            return
        if parts[-1] in ("status", "events", "arena"):
            return
        if len(parts) == 4 and parts[2] == "ghost":
            return  # its own token, seen by its own session
        with lock:
            counts["received"] += 1
            keys.add(key)
        if parts[-1] == "scan" and len(parts) == 4:
            sec, nanosec = stamp_of(bytes(sample.payload.to_bytes()))
            s.put(f"paddock/{parts[1]}/{parts[2]}/drive",
                  drive(sec, nanosec, parts[2], 0.4189, 8.0))
            with lock:
                counts["stamped_drives_sent"] += 1

    s.declare_subscriber("paddock/**", on_sample, allowed_origin=zenoh.Locality.REMOTE)
    s.liveliness().declare_subscriber("paddock/**", on_sample, history=True)
    nxt = s.declare_subscriber("paddock/league/next")
    end = time.time() + a.seconds
    while time.time() < end:
        while True:
            sample = nxt.try_recv()
            if sample is None:
                break
            ann = json.loads(bytes(sample.payload.to_bytes()))
            race = ann.get("race", "")
            if race.endswith("." + a.victim):
                races[race] = [c["car"] for c in ann.get("cars", [])]
                # The agent tokens are not this worker's to give.
                if race not in tokens:
                    tokens[race] = s.liveliness().declare_token(f"paddock/{race}/ghost/agent")
        for race, cars in races.items():
            for car in cars:
                s.put(f"paddock/{race}/{car}/drive", drive(0, 0, car, 0.4189, 8.0))
                counts["drives_sent"] += 1
        time.sleep(0.02)
    with lock:
        out = dict(counts, races=sorted(races), keys=sorted(keys)[:20])
    with open(a.out, "w") as f:
        json.dump(out, f)
    s.close()


if __name__ == "__main__":
    main()
