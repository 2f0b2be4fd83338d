#!/usr/bin/env python3
"""Sprout's plant role in Python: a template for a lab's own hardware bridge.

Publishes PlantState on sprout/<instance>/state, takes ControlInput from
sprout/<instance>/input, with the plant-role watchdog (no fresh input for
watchdog_periods * ts -> u = 0, flagged). The contract is docs/bridge.md.
Adapt `Robot` (apply a velocity for dt, read q) to your hardware.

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

F3 = ctypes.c_double * 3


class PlantState(ctypes.Structure):  # field order exactly as ipc/src/msg/state.rs
    _fields_ = [("seq", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64),
                ("sim_time", ctypes.c_double), ("q", F3), ("p", F3), ("u_applied", F3),
                ("input_seq", ctypes.c_uint64), ("input_received_ns", ctypes.c_uint64),
                ("flags", ctypes.c_uint32), ("_reserved", ctypes.c_uint32)]

    @staticmethod
    def type_name():
        return "sprout::PlantState"


class ControlInput(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64),
                ("state_seq", ctypes.c_uint64), ("state_stamp_ns", ctypes.c_uint64),
                ("state_received_ns", ctypes.c_uint64), ("sim_time", ctypes.c_double),
                ("u", F3), ("solve_time_us", ctypes.c_double), ("kkt_residual", ctypes.c_double),
                ("status", ctypes.c_uint32), ("sqp_iterations", ctypes.c_uint32),
                ("qp_iterations", ctypes.c_uint32), ("_reserved", ctypes.c_uint32)]

    @staticmethod
    def type_name():
        return "sprout::ControlInput"


SAFE_INPUT, STALE_INPUT, NO_INPUT_YET, FINAL = 1 << 0, 1 << 1, 1 << 2, 1 << 6


def now_ns():  # the clock every Sprout stamp uses
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def fk(q):  # tip position p = fk(q), smooth through theta = 0
    s, th, ph = q
    if abs(th) < 1e-4:
        c, sc = th / 2 - th**3 / 24, 1 - th**2 / 6
    else:
        c, sc = (1 - math.cos(th)) / th, math.sin(th) / th
    return [s * math.cos(ph) * c, s * math.sin(ph) * c, s * sc]


class Robot:
    """The thing to replace: here an ideal kinematic robot q += dt * u."""

    def __init__(self, q0):
        self.q = list(q0)

    def apply(self, u, dt):  # drive with u for dt; return the u realised
        u = [max(u[0], 0.0), u[1], u[2]]  # it can only grow
        self.q = [a + dt * b for a, b in zip(self.q, u)]
        return u

    def configuration(self):
        return list(self.q)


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
    robot = Robot([sc["initial"][k] for k in ("s", "theta", "phi")])

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = (iox2.NodeBuilder.new().name(iox2.NodeName.new(f"sprout-pyplant-{a.instance}"))
            .create(iox2.ServiceType.Ipc))
    state_svc, state_ev = topic(node, f"sprout/{a.instance}/state", PlantState)
    input_svc, input_ev = topic(node, f"sprout/{a.instance}/input", ControlInput)
    publisher, notifier = state_svc.publisher_builder().create(), state_ev.notifier_builder().create()
    inputs, wakeup = input_svc.subscriber_builder().buffer_size(4).create(), input_ev.listener_builder().create()

    dt, t0 = 1.0 / a.rate_hz, now_ns()
    held, held_seq, held_rx, u_applied, flags = [0.0] * 3, 0, 0, [0.0] * 3, NO_INPUT_YET | SAFE_INPUT
    k = 0
    try:
        while True:
            t, q = k * dt, robot.configuration()
            p = fk(q)
            last = (goal is not None and math.dist(p, goal) < tol) or t >= duration - dt / 2
            publisher.send_copy(PlantState(k + 1, now_ns(), t, F3(*q), F3(*p), F3(*u_applied),
                                           held_seq, held_rx, flags | (FINAL if last else 0), 0))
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
                    held, held_seq, held_rx = list(msg.u), msg.seq, now_ns()
                    sample.delete()
            age = (now_ns() - held_rx) * 1e-9
            if held_seq == 0:  # the watchdog rule of docs/bridge.md
                u, flags = [0.0] * 3, NO_INPUT_YET | SAFE_INPUT
            elif age > watchdog:
                u, flags = [0.0] * 3, STALE_INPUT | SAFE_INPUT
            elif not all(map(math.isfinite, held)):
                u, flags = [0.0] * 3, SAFE_INPUT
            else:
                u, flags = held, 0
            u_applied = robot.apply(u, dt)
            k += 1
    except (KeyboardInterrupt, iox2.ListenerWaitError) as e:  # SIGINT / SIGTERM
        print(f"plant.py: stopping ({e!r})", file=sys.stderr)
    finally:
        robot.apply([0.0] * 3, 0.0)  # real hardware: stop the actuators here


if __name__ == "__main__":
    main()
