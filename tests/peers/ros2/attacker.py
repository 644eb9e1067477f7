"""A third participant on the car's DDS domain, played by Eclipse Cyclone DDS:
what anyone on the domain can do without a key. It floods the sensor topics
with a "clear road", publishes Bool(false) on the e-stop topic and its own
drives, and a frozen camera picture; it also watches the e-stop topic.

Driven line by line on stdin by the Rust tests; answers one JSON line per
command on stdout.
"""
import math
import os
import sys
import threading
import time

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from dds_peer import BEST_EFFORT, LATCHED, RELIABLE, answer, header, paced
from ros2_types import *

dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
writers = {}
lock = threading.Lock()
estops = []  # (t, data) seen on the e-stop topic; t: the writer's source timestamp, s (wall clock)


def writer(name, kind, qos):
    if name not in writers:
        writers[name] = DataWriter(dp, Topic(dp, name, kind), qos=qos)
    return writers[name]


def clear_scan(n=360):
    inc = 2 * math.pi / n
    return LaserScan_(header=header("laser"), angle_min=-math.pi, angle_max=-math.pi + inc * (n - 1),
                      angle_increment=inc, time_increment=0.1 / n, scan_time=0.1,
                      range_min=0.15, range_max=12.0, ranges=[math.inf] * n, intensities=[])


def clear_range():
    return Range_(header=header("sonar"), radiation_type=0, field_of_view=0.5,
                  min_range=0.02, max_range=4.0, range=math.inf)


def stamp(s):
    # When the writer wrote it: the gateway's repeats as it sent them, not as
    # this process (normal priority, maybe starved) got round to reading them.
    info = getattr(s, "sample_info", None)
    ts = getattr(info, "source_timestamp", None)
    return ts / 1e9 if ts and ts > 0 else time.time()


def watcher():
    # A deep history: a late take still sees every sample.
    qos = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(256),
              Policy.Durability.TransientLocal)
    r = DataReader(dp, Topic(dp, "rt/teleop/estop", Bool_), qos=qos)
    while True:
        got = False
        for s in r.take(N=64):
            got = True
            if not hasattr(s, "data"):  # an InvalidSample: a writer went away
                continue
            with lock:
                estops.append((stamp(s), bool(s.data)))
        if not got:
            time.sleep(0.0005)


threading.Thread(target=watcher, daemon=True).start()
answer(ready=True, pid=os.getpid())

for line in sys.stdin:
    cmd = line.split()
    if not cmd:
        continue
    op, args = cmd[0], cmd[1:]
    if op == "blind":
        # blind HZ SECONDS TOPIC...: all-inf scans on rt/scan and inf on each sonar topic.
        hz, secs, sonars = float(args[0]), float(args[1]), args[2:]
        scan_w = writer("rt/scan", LaserScan_, BEST_EFFORT)
        range_ws = [writer("rt" + t, Range_, BEST_EFFORT) for t in sonars]
        scan = clear_scan()

        def send():
            scan_w.write(scan)
            for w in range_ws:
                w.write(clear_range())
        n = paced(hz, send, seconds=secs)
        answer(sent=n)
    elif op == "release":
        # release SPEED SECONDS: one Bool(false) on the e-stop topic, then drives at SPEED for SECONDS.
        speed, secs = float(args[0]), float(args[1])
        estop_w = writer("rt/teleop/estop", Bool_, LATCHED)
        drive_w = writer("rt/drive", AckermannDriveStamped_, RELIABLE)
        t_false = time.time()
        estop_w.write(Bool_(data=False))
        n = paced(100.0, lambda: drive_w.write(
            AckermannDriveStamped_(header=header("base_link"), drive=AckermannDrive_(speed=speed))), seconds=secs)
        time.sleep(0.2)
        with lock:
            after = [t for t, d in estops if d and t > t_false]
        answer(sent=n, true_after_ms=(min(after) - t_false) * 1000 if after else None)
    elif op == "camera":
        # camera HZ SECONDS FILE: a frozen picture at HZ.
        hz, secs = float(args[0]), float(args[1])
        with open(args[2], "rb") as f:
            data = list(f.read())
        w = writer("rt/camera/image_raw/compressed", CompressedImage_,
                   Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1)))
        n = paced(hz, lambda: w.write(CompressedImage_(header=header("camera"), format="jpeg", data=data)),
                  seconds=secs)
        answer(sent=n)
    elif op == "seen":
        # seen SECONDS: wait (at most SECONDS) until the e-stop topic has been heard at all (discovery done).
        end = time.monotonic() + float(args[0])
        while time.monotonic() < end:
            with lock:
                if estops:
                    break
            time.sleep(0.01)
        with lock:
            answer(seen=len(estops))
    elif op == "watch":
        # watch SECONDS: the e-stop messages seen in that window: how many true, the longest gap between them.
        secs = float(args[0])
        t0 = time.time()
        time.sleep(secs)
        t1 = time.time()
        with lock:
            seen = [(t, d) for t, d in estops if t0 <= t <= t1]
        trues = [t for t, d in seen if d]
        gaps = sorted(b - a for a, b in zip(trues, trues[1:]))
        answer(true=len(trues), false=len(seen) - len(trues),
               median_gap_ms=gaps[len(gaps) // 2] * 1000 if gaps else None,
               max_gap_ms=gaps[-1] * 1000 if gaps else None)
    elif op == "quit":
        answer(ok=True)
        break
    else:
        answer(error=f"unknown command {op}")
