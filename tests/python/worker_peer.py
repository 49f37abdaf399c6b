#!/usr/bin/env python3
"""A worker turned hostile, for tests/workers.rs.

    worker_peer.py --credentials wb.json5 --me wb --victim wa --seconds 20 --out attack.json

With its own (valid) worker credentials, for --seconds, in a loop:

- reports races it does not hold: on its own report key, a `ran` report of
  race 0 on leases 1 to 8 (the victim's), with no files; counts the
  answers by kind (the coordinator must ignore them), and apart the
  queries that no answer reached in time (`report_timeout`);
- claims under the victim's name (a query on .../claim/<victim>) and asks
  the victim's files (paddock/workers/<victim>/files/**): counts every
  answer, errors included (the access control must let none through);
- announces a tournament of its own (a token and a claim queryable on
  paddock/tournaments/fake-*): counts the claims that reach it.

Writes the counts.
"""
import argparse
import json
import time

import zenoh


def answered(reply):
    """False for Zenoh's own error reply when no answer came in time: on its
    own report key (which the access control lets it query) the coordinator
    was slow, or ending; not an answer of the coordinator's."""
    return reply.ok is not None or reply.err.payload.to_string() != "Timeout"


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--credentials", required=True)
    p.add_argument("--me", required=True)
    p.add_argument("--victim", required=True)
    p.add_argument("--seconds", type=float, default=20)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    s = zenoh.open(zenoh.Config.from_file(a.credentials))
    counts = {"report_accepted": 0, "report_ignored": 0, "report_other": 0,
              "report_timeout": 0,
              "victim_claim_replies": 0, "victim_file_replies": 0,
              "fake_claims_received": 0, "reports_sent": 0}
    fake = "fake-00000000"

    def on_claim(q):
        counts["fake_claims_received"] += 1

    token = s.liveliness().declare_token(f"paddock/tournaments/{fake}")
    queryable = s.declare_queryable(f"paddock/tournaments/{fake}/claim/*", on_claim)
    tournaments = set()

    def on_token(sample):
        t = str(sample.key_expr).split("/")[-1]
        if t == fake:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            tournaments.discard(t)
        else:
            tournaments.add(t)

    sub = s.liveliness().declare_subscriber("paddock/tournaments/*", on_token, history=True)
    end = time.time() + a.seconds
    while time.time() < end:
        for t in list(tournaments):
            for lease in range(1, 9):
                body = json.dumps({"worker": a.me, "index": 0, "lease": lease,
                                   "outcome": "ran", "files": []})
                counts["reports_sent"] += 1
                for r in s.get(f"paddock/tournaments/{t}/report/{a.me}", payload=body, timeout=2.0):
                    if r.ok is None:
                        counts["report_other" if answered(r) else "report_timeout"] += 1
                        continue
                    text = r.ok.payload.to_string()
                    if "accepted" in text:
                        counts["report_accepted"] += 1
                    elif "ignored" in text:
                        counts["report_ignored"] += 1
                    else:
                        counts["report_other"] += 1
            claim = json.dumps({"worker": a.victim, "version": "0.1.0"})
            # Every answer, a timeout too: the query got past the access
            # control to a queryable.
            for _ in s.get(f"paddock/tournaments/{t}/claim/{a.victim}", payload=claim, timeout=1.0):
                counts["victim_claim_replies"] += 1
        for _ in s.get(f"paddock/workers/{a.victim}/files/**?chunk=0", timeout=1.0):
            counts["victim_file_replies"] += 1
        time.sleep(0.2)
    sub.undeclare()
    queryable.undeclare()
    token.undeclare()
    json.dump(counts, open(a.out, "w"))
    s.close()


if __name__ == "__main__":
    main()
