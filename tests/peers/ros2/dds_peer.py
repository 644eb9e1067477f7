"""What the Cyclone DDS peers (car_peer.py, attacker.py) share: the QoS the
F1TENTH stack uses, a stamped header, the paced send loop of their floods,
and their one-JSON-line answers to the Rust tests.
"""
import json
import sys
import time

from cyclonedds.core import Policy, Qos
from cyclonedds.util import duration

from ros2_types import Header_, Time_

BEST_EFFORT = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(16))
RELIABLE = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(64))
LATCHED = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(1),
              Policy.Durability.TransientLocal)


def header(frame):
    t = time.time()
    return Header_(stamp=Time_(sec=int(t), nanosec=int((t % 1) * 1e9)), frame_id=frame)


def paced(hz, send, seconds=None, count=None):
    """Call `send` at `hz` for `seconds`, or `count` times; returns how many.

    Each call is due 1/hz after the previous one was due, not after it
    returned: a slow write is caught up, not stretched into a lower rate.
    """
    n, t = 0, time.monotonic()
    end = t + seconds if seconds is not None else None
    while (end is None or time.monotonic() < end) and (count is None or n < count):
        send()
        n += 1
        t += 1.0 / hz
        d = t - time.monotonic()
        if d > 0:
            time.sleep(d)
    return n


def answer(**kw):
    sys.stdout.write(json.dumps(kw) + "\n")
    sys.stdout.flush()
