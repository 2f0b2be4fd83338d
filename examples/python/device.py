#!/usr/bin/env python3
"""A device for sprout-bridge in Python that measures what a lab measures:
the tip (as a camera or motion capture would, `latency` late) and the
everted length (as a spool encoder would), not the configuration q. The
bridge estimates q from them when its scenario has [plant.sensors]
(docs/bridge.md, "Devices that measure a tip, not q"). Standard library
only; one section; the robot here is a kinematic simulation q += dt*u
with the device-side watchdog: replace `Robot` with your hardware.

    python3 examples/python/device.py --port 7700 --latency 0.03
    sprout-bridge --tcp 127.0.0.1:7700 --clock realtime --scenario S ...

Prints "PORT <n>" once listening on 127.0.0.1 (--port 0: any free port).
"""

import argparse
import math
import socket
import sys
import time
from collections import deque

VERSION = 2
WATCHDOG_S = 0.100  # no valid $U for this long -> u = 0


def checksum(body: str) -> int:
    c = 0
    for ch in body.encode():
        c ^= ch
    return c


def frame(body: str) -> bytes:
    return f"${body}*{checksum(body):02X}\n".encode()


def decode(line: str):
    """The fields of a valid frame, or None."""
    line = line.strip()
    if not line.startswith("$") or "*" not in line:
        return None
    body, _, hh = line[1:].rpartition("*")
    try:
        if int(hh, 16) != checksum(body):
            return None
    except ValueError:
        return None
    return body.split(",")


class Robot:
    """One constant-curvature section q = [s, theta, phi], driven by u."""

    def __init__(self, q0):
        self.q = list(q0)
        self.u = [0.0, 0.0, 0.0]

    def step(self, dt):
        for i in range(3):
            self.q[i] += dt * self.u[i]

    def tip(self):
        s, th, ph = self.q
        vr = th / 2.0 if abs(th) < 1e-6 else (1.0 - math.cos(th)) / th
        sc = 1.0 if abs(th) < 1e-6 else math.sin(th) / th
        return (s * math.cos(ph) * vr, s * math.sin(ph) * vr, s * sc)


def serve(conn, robot, latency, period):
    conn.setblocking(False)
    buf = b""
    last_cmd = None
    captured = deque()  # (capture time, tip) waiting for the tracker's latency
    last = next_frame = time.monotonic()
    while True:
        try:
            data = conn.recv(4096)
            if not data:
                return
            buf += data
        except BlockingIOError:
            pass
        while b"\n" in buf:
            raw, buf = buf.split(b"\n", 1)
            f = decode(raw.decode(errors="replace"))
            if not f:
                continue
            if f[0] == "H":
                conn.sendall(frame(f"H,{VERSION},1,python-device"))
            elif f[0] == "U" and len(f) == 5:
                try:
                    u = [float(v) for v in f[2:5]]
                except ValueError:
                    continue
                if all(math.isfinite(v) for v in u):
                    u[0] = max(u[0], 0.0)  # growth only
                    robot.u = u
                    last_cmd = time.monotonic()
        now = time.monotonic()
        if last_cmd is None or now - last_cmd > WATCHDOG_S:
            robot.u = [0.0, 0.0, 0.0]
        robot.step(now - last)
        last = now
        if now >= next_frame:
            next_frame = now + period
            captured.append((now, robot.tip()))
            out = b""
            while captured and now - captured[0][0] >= latency:
                at, p = captured.popleft()
                age_us = int((now - at) * 1e6)
                out += frame(f"T,{age_us},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}")
            out += frame(f"L,0,{robot.q[0]:.6f}")
            conn.sendall(out)
        time.sleep(0.001)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--latency", type=float, default=0.03, help="tracker latency (s)")
    ap.add_argument("--period", type=float, default=0.01, help="frame period (s)")
    ap.add_argument("--q0", type=float, nargs=3, default=[0.4, 0.0, 0.0])
    a = ap.parse_args()
    ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    ls.bind(("127.0.0.1", a.port))
    ls.listen(1)
    print(f"PORT {ls.getsockname()[1]}", flush=True)
    robot = Robot(a.q0)
    while True:
        conn, _ = ls.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            serve(conn, robot, a.latency, a.period)
        except (ConnectionError, OSError):
            pass
        finally:
            conn.close()
            robot.u = [0.0, 0.0, 0.0]  # link down: the robot stops
            print("disconnected", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
