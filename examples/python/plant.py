#!/usr/bin/env python3
"""Sprout's plant role in Python: a template for a lab's own hardware bridge.

Publishes PlantState on sprout/<instance>/state, takes ControlInput from
sprout/<instance>/input, with the plant-role watchdog (no fresh input for
watchdog_periods * ts -> u = 0, flagged). The contract is docs/bridge.md
(wire v3: up to four sections, q = [s, theta_1, phi_1, ..., theta_n, phi_n]).
Adapt `Robot` (apply a velocity for dt, read q) to your hardware. A robot
that measures only its tip and length (a camera, an encoder) needs the
estimator: run sprout-bridge with [plant.sensors] and a device like
examples/python/device.py instead.

    python3 -m pip install iceoryx2==0.10.0
    python3 examples/python/plant.py --instance lab1 --scenario scenarios/tracking.toml
    # then sprout-reference and sprout-controller with --clock realtime
"""

import argparse
import ctypes
import faulthandler
import math
import sys
import signal
import time
import tomllib

import iceoryx2 as iox2

MAX_SECTIONS = 4
MAX_DOF = 2 * MAX_SECTIONS + 1
F3, FD = ctypes.c_double * 3, ctypes.c_double * MAX_DOF


class PlantState(ctypes.Structure):  # field order exactly as ipc/src/msg/state.rs
    _fields_ = [("seq", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64),
                ("sim_time", ctypes.c_double), ("q", FD), ("p", F3), ("u_applied", FD),
                ("input_seq", ctypes.c_uint64), ("input_received_ns", ctypes.c_uint64),
                ("flags", ctypes.c_uint32), ("sections", ctypes.c_uint32)]

    @staticmethod
    def type_name():
        return "sprout::PlantState2"


class ControlInput(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64),
                ("state_seq", ctypes.c_uint64), ("state_stamp_ns", ctypes.c_uint64),
                ("state_received_ns", ctypes.c_uint64), ("sim_time", ctypes.c_double),
                ("u", FD), ("solve_time_us", ctypes.c_double), ("kkt_residual", ctypes.c_double),
                ("status", ctypes.c_uint32), ("sqp_iterations", ctypes.c_uint32),
                ("qp_iterations", ctypes.c_uint32), ("sections", ctypes.c_uint32),
                ("controller_id", ctypes.c_uint64)]

    @staticmethod
    def type_name():
        return "sprout::ControlInput3"


SAFE_INPUT, STALE_INPUT, NO_INPUT_YET, FINAL = 1 << 0, 1 << 1, 1 << 2, 1 << 6


def now_ns():  # the clock every Sprout stamp uses
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def c_sc(th):  # (1 - cos th)/th and sin th/th, smooth through th = 0
    if abs(th) < 1e-4:
        return th / 2 - th**3 / 24, 1 - th**2 / 6
    return 2 * math.sin(th / 2) ** 2 / th, math.sin(th) / th


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def fk(q, proximal):  # tip p = fk(q) of n sections (docs/model.md §7), q = [s, th1, ph1, ...]
    rot, p = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0]
    lengths = list(proximal) + [q[0]]  # the distal section grows
    for i, ell in enumerate(lengths):
        th, ph = q[1 + 2 * i], q[2 + 2 * i]
        c, sc = c_sc(th)
        t = [ell * math.cos(ph) * c, ell * math.sin(ph) * c, ell * sc]
        p = [p[r] + sum(rot[r][k] * t[k] for k in range(3)) for r in range(3)]
        cp, sp, ct, st = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
        rz = [[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]]
        ry = [[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]]
        rzt = [[cp, sp, 0.0], [-sp, cp, 0.0], [0.0, 0.0, 1.0]]
        rot = matmul(rot, matmul(rz, matmul(ry, rzt)))  # R_i = Rz(ph) Ry(th) Rz(-ph)
    return p


class Robot:
    """The thing to replace: here an ideal kinematic robot q += dt * u."""

    def __init__(self, q0):
        self.q = list(q0)

    def apply(self, u, dt):  # drive with u for dt; return the u realised
        u = [max(u[0], 0.0)] + list(u[1:len(self.q)])  # it can only grow
        self.q = [a + dt * b for a, b in zip(self.q, u)]
        return u

    def configuration(self):
        return list(self.q)


def initial_q(sc, n):  # [s, th1, ph1, ...] from the scenario's `initial`
    init = sc["initial"]
    per = {k: init.get(k, 0.0) for k in ("theta", "phi")}
    per = {k: (v if isinstance(v, list) else [v] * n) for k, v in per.items()}
    if any(len(v) != n for v in per.values()):
        sys.exit(f"plant.py: initial.theta/phi need {n} values (one per section)")
    q = [init["s"]]
    for i in range(n):
        q += [per["theta"][i], per["phi"][i]]
    return q


def padded(v):  # a q or u of 2n + 1 entries as the message's MAX_DOF array
    return FD(*(list(v) + [0.0] * (MAX_DOF - len(v))))


def topic(node, name, payload):  # the settings of sprout_ipc::link::settings
    svc = (node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(payload)
           .enable_safe_overflow(True).history_size(1).subscriber_max_buffer_size(256)
           .subscriber_max_borrowed_samples(2).max_publishers(2).max_subscribers(8)
           .max_nodes(16).open_or_create())
    event = (node.service_builder(iox2.ServiceName.new(name + "/event")).event()
             .max_notifiers(4).max_listeners(8).max_nodes(16).open_or_create())
    return svc, event


stop = False  # set by SIGINT / SIGTERM


def _request_stop(signum, frame):
    global stop
    stop = True
    raise KeyboardInterrupt


def main():
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 <pid>` prints where it is
    signal.signal(signal.SIGTERM, _request_stop)
    signal.signal(signal.SIGINT, _request_stop)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instance", default="default")
    ap.add_argument("--scenario", required=True, help="scenario .toml file")
    ap.add_argument("--rate-hz", type=float, default=100.0)
    a = ap.parse_args()
    with open(a.scenario, "rb") as f:
        sc = tomllib.load(f)
    ts, duration = sc.get("ts", 0.1), sc["duration"]
    watchdog = sc.get("plant", {}).get("watchdog_periods", 3.0) * ts
    ref = sc.get("reference", {})
    goal = ref.get("position") if ref.get("kind") == "goal" and sc.get("stop_at_goal") else None
    tol = sc.get("goal_tolerance", 0.01)
    proximal = sc.get("proximal_lengths", [])
    n = len(proximal) + 1
    if n > MAX_SECTIONS:
        sys.exit(f"plant.py: at most {MAX_SECTIONS} sections")
    dof = 2 * n + 1
    robot = Robot(initial_q(sc, n))

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = (iox2.NodeBuilder.new().name(iox2.NodeName.new(f"sprout-pyplant-{a.instance}"))
            .create(iox2.ServiceType.Ipc))
    state_svc, state_ev = topic(node, f"sprout/{a.instance}/state", PlantState)
    input_svc, input_ev = topic(node, f"sprout/{a.instance}/input", ControlInput)
    publisher, notifier = state_svc.publisher_builder().create(), state_ev.notifier_builder().create()
    inputs, wakeup = input_svc.subscriber_builder().buffer_size(4).create(), input_ev.listener_builder().create()

    dt, t0 = 1.0 / a.rate_hz, now_ns()
    held, held_seq, held_rx, u_applied, flags = [0.0] * dof, 0, 0, [0.0] * dof, NO_INPUT_YET | SAFE_INPUT
    held_id, dropped = 0, 0  # the controller whose inputs are taken; inputs the takeover rule dropped
    k = 0
    try:
        while True:
            t, q = k * dt, robot.configuration()
            p = fk(q, proximal)
            last = (goal is not None and math.dist(p, goal) < tol) or t >= duration - dt / 2
            publisher.send_copy(PlantState(k + 1, now_ns(), t, padded(q), F3(*p), padded(u_applied),
                                           held_seq, held_rx, flags | (FINAL if last else 0), n))
            notifier.notify()  # Rust subscribers sleep on the event service
            if last:
                return
            tick_end = t0 + int((k + 1) * dt * 1e9)
            # Sleep, waking on inputs. iceoryx2 waits with SO_RCVTIMEO (1 µs
            # resolution): a timeout under 1 µs would mean "forever".
            while (left := tick_end - now_ns()) >= 1000:
                try:
                    wakeup.timed_wait(iox2.Duration.from_nanos(left))
                except iox2.ListenerWaitError as e:  # a signal: stop only if asked to
                    if stop:
                        raise
                    print(f"plant.py: listener wait interrupted ({e!r}), going on", file=sys.stderr)
                while (sample := inputs.receive()) is not None:
                    msg = sample.payload().contents
                    # The takeover rule of docs/bridge.md: one controller at
                    # a time, each input newer than the last; another only
                    # after the current one was silent for the watchdog span.
                    rx = now_ns()
                    same = msg.controller_id == held_id
                    if held_seq == 0 or (same and msg.seq > held_seq) or \
                            (not same and (rx - held_rx) * 1e-9 >= watchdog):
                        # An input for another robot (other n) is not finite for us.
                        ok = msg.sections == n
                        held = list(msg.u)[:dof] if ok else [math.nan] * dof
                        held_seq, held_rx, held_id = msg.seq, rx, msg.controller_id
                    else:
                        dropped += 1
                    sample.delete()
            age = (now_ns() - held_rx) * 1e-9
            if held_seq == 0:  # the watchdog rule of docs/bridge.md
                u, flags = [0.0] * dof, NO_INPUT_YET | SAFE_INPUT
            elif age > watchdog:
                u, flags = [0.0] * dof, STALE_INPUT | SAFE_INPUT
            elif not all(map(math.isfinite, held)):
                u, flags = [0.0] * dof, SAFE_INPUT
            else:
                u, flags = held, 0
            u_applied = robot.apply(u, dt)
            k += 1
    except (KeyboardInterrupt, iox2.ListenerWaitError) as e:  # SIGINT / SIGTERM
        print(f"plant.py: stopping ({e!r})", file=sys.stderr)
    finally:
        robot.apply([0.0] * dof, 0.0)  # real hardware: stop the actuators here
        if dropped:
            print(f"plant.py: {dropped} input(s) dropped by the takeover rule", file=sys.stderr)


if __name__ == "__main__":
    main()
