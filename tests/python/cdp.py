#!/usr/bin/env python3
"""Drives headless Chromium over the DevTools protocol for the viewer tests.

    cdp.py CHROMIUM URL [--snapshots N] [--interval S] [--wait S]
           [--before JS] [--screenshot FILE]

Opens URL at 1280 x 900, waits --wait seconds, runs --before (a JS
statement, e.g. a click), then evaluates `window.paddockSnapshot()` N times,
--interval seconds apart, and prints one JSON object:
{"snapshots": [...], "errors": [...console errors and exceptions...]}.
Needs the `websocket-client` package.
"""

import argparse
import base64
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

import websocket


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Page:
    def __init__(self, ws_url):
        # No Origin header: Chromium refuses a DevTools client that sends one
        # unless started with --remote-allow-origins (Debian's 148 does).
        self.ws = websocket.create_connection(ws_url, timeout=30, suppress_origin=True)
        self.next_id = 0
        self.errors = []

    def call(self, method, **params):
        self.next_id += 1
        mid = self.next_id
        self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.note(msg)

    def note(self, msg):
        m = msg.get("method")
        p = msg.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            self.errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            self.errors.append(d.get("exception", {}).get("description") or d.get("text", "exception"))
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            e = p["entry"]
            # Chromium asks every page for /favicon.ico; the viewer has none.
            if "favicon.ico" not in e.get("url", ""):
                self.errors.append(f"{e.get('source')}: {e.get('text')} {e.get('url', '')}")

    def pump(self, seconds):
        """Reads events for `seconds` (console errors land in self.errors)."""
        end = time.time() + seconds
        while time.time() < end:
            self.ws.settimeout(max(0.05, end - time.time()))
            try:
                self.note(json.loads(self.ws.recv()))
            except websocket.WebSocketTimeoutException:
                pass
        self.ws.settimeout(30)

    def eval(self, expr):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r.get("result", {}).get("value")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("chromium")
    ap.add_argument("url")
    ap.add_argument("--snapshots", type=int, default=2)
    ap.add_argument("--interval", type=float, default=1.0)
    ap.add_argument("--wait", type=float, default=3.0)
    ap.add_argument("--before", default=None)
    ap.add_argument("--screenshot", default=None)
    a = ap.parse_args()
    port = free_port()
    profile = tempfile.mkdtemp(prefix="paddock-cdp-")
    chrome = subprocess.Popen(
        [a.chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--remote-debugging-port={port}", f"--user-data-dir={profile}",
         "--window-size=1280,900", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ws_url = None
        for _ in range(200):
            try:
                targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=1))
                pages = [t for t in targets if t.get("type") == "page"]
                if pages:
                    ws_url = pages[0]["webSocketDebuggerUrl"]
                    break
            except OSError:
                pass
            time.sleep(0.1)
        if ws_url is None:
            sys.exit("chromium did not open its DevTools port")
        page = Page(ws_url)
        for domain in ("Runtime", "Log", "Page"):
            page.call(f"{domain}.enable")
        page.call("Page.navigate", url=a.url)
        page.pump(a.wait)
        if a.before:
            page.eval(a.before)
            page.pump(1.0)
        snaps = []
        for i in range(a.snapshots):
            if i:
                page.pump(a.interval)
            snaps.append(page.eval("window.paddockSnapshot ? window.paddockSnapshot() : null"))
        if a.screenshot:
            shot = page.call("Page.captureScreenshot", format="png")
            with open(a.screenshot, "wb") as f:
                f.write(base64.b64decode(shot["data"]))
        print(json.dumps({"snapshots": snaps, "errors": page.errors}))
    finally:
        chrome.terminate()
        try:
            chrome.wait(10)
        except subprocess.TimeoutExpired:
            chrome.kill()
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    main()
