"""A ROS 2 car as seen over DDS, played by Eclipse Cyclone DDS (not our code):
publishes Imu, LaserScan and its camera's CompressedImage, reads
AckermannDriveStamped and the e-stop Bool.

Driven line by line on stdin by the Rust tests; answers one JSON line per
command on stdout. Every topic is a rosidl one (`rt/drive`, ...); QoS as the
F1TENTH stack uses: sensors best effort, commands reliable.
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

from dds_peer import BEST_EFFORT, LATCHED, RELIABLE, answer, header, paced
from ros2_types import *

if os.environ.get("PEER_REALTIME"):
    # For the latency bench: the measuring end at SCHED_FIFO 20 (before the
    # participant, so Cyclone's own threads inherit it), so its wake-ups do
    # not add to what it measures. Where refused, it stays as it is.
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
    except (AttributeError, PermissionError, OSError):
        pass

dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
imu_w = DataWriter(dp, Topic(dp, "rt/sensors/imu/raw", Imu_), qos=BEST_EFFORT)
scan_w = DataWriter(dp, Topic(dp, "rt/scan", LaserScan_), qos=BEST_EFFORT)
camera_w = DataWriter(dp, Topic(dp, "rt/camera/image_raw/compressed", CompressedImage_),
                      qos=Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1)))
drive_r = DataReader(dp, Topic(dp, "rt/drive", AckermannDriveStamped_), qos=RELIABLE)
estop_r = DataReader(dp, Topic(dp, "rt/teleop/estop", Bool_), qos=LATCHED)

lock = threading.Lock()
drives = []          # (monotonic t, speed, steer, frame_id)
estops = []          # (monotonic t, data)
mark = None          # monotonic t of the last "mark"
state = {"imu_hz": 0.0, "acc": [0.1, 0.2, 9.81], "scan": False, "wall": 2.0,
         "camera_hz": 0.0, "jpeg": [], "frames": 0}


def imu(acc, frame="imu", gyro=(0.0, 0.0, 0.05)):
    return Imu_(header=header(frame), orientation_covariance=[-1.0] + [0.0] * 8,
                angular_velocity=Vector3_(*gyro), linear_acceleration=Vector3_(*acc))


def scan(n=360, wall=2.0):
    inc = 2 * math.pi / n
    ranges = [8.0] * n
    # A wall ahead: the beams around bearing 0 (index n/2) see it.
    for i in range(n // 2 - 10, n // 2 + 11):
        ranges[i] = wall
    return LaserScan_(header=header("laser"), angle_min=-math.pi, angle_max=-math.pi + inc * (n - 1),
                      angle_increment=inc, time_increment=0.1 / n, scan_time=0.1,
                      range_min=0.15, range_max=12.0, ranges=ranges, intensities=[])


def camera():
    # A camera driver of its own: frames never wait behind the IMU, nor it behind them.
    nxt = time.monotonic()
    while True:
        with lock:
            hz, jpeg = state["camera_hz"], state["jpeg"]
        now = time.monotonic()
        if hz > 0 and now >= nxt:
            camera_w.write(CompressedImage_(header=header("camera"), format="jpeg", data=jpeg))
            with lock:
                state["frames"] += 1
            nxt = max(nxt + 1.0 / hz, now)
        time.sleep(0.001)


def bad_images():
    # Refused by the gateway, and counted: not JPEG by format, by content, cut short.
    good = state["jpeg"]
    camera_w.write(CompressedImage_(header=header("camera"), format="png", data=good))
    time.sleep(0.05)
    camera_w.write(CompressedImage_(header=header("camera"), format="jpeg", data=list(b"\x89PNG\r\n\x1a\n" + bytes(64))))
    time.sleep(0.05)
    camera_w.write(CompressedImage_(header=header("camera"), format="jpeg", data=good[: len(good) // 2]))
    time.sleep(0.05)
    return 3


def publisher():
    next_imu = next_scan = time.monotonic()
    while True:
        now = time.monotonic()
        with lock:
            hz, acc, sc, wall = state["imu_hz"], list(state["acc"]), state["scan"], state["wall"]
        if hz > 0 and now >= next_imu:
            imu_w.write(imu(acc))
            next_imu = max(next_imu + 1.0 / hz, now)
        if sc and now >= next_scan:
            scan_w.write(scan(wall=wall))
            next_scan = max(next_scan + 0.1, now)
        time.sleep(0.001)


def reader():
    while True:
        got = False
        for s in drive_r.take(N=64):
            got = True
            # A writer going away arrives as an InvalidSample (dispose/unregister): no data.
            if not hasattr(s, "drive"):
                continue
            with lock:
                drives.append((time.monotonic(), s.drive.speed, s.drive.steering_angle, s.header.frame_id))
        for s in estop_r.take(N=16):
            got = True
            if not hasattr(s, "data"):
                continue
            with lock:
                estops.append((time.monotonic(), s.data))
        if not got:
            time.sleep(0.0005)


def stats(seconds):
    t0 = time.monotonic()
    time.sleep(seconds)
    with lock:
        got = [d for d in drives if d[0] >= t0]
    gaps = sorted(b[0] - a[0] for a, b in zip(got, got[1:]))
    p99 = gaps[min(len(gaps) - 1, int(len(gaps) * 0.99))] if gaps else None
    last = got[-1] if got else None
    return dict(count=len(got), rate=len(got) / seconds, p99_gap=p99,
                speed=last[1] if last else None, steer=last[2] if last else None,
                frame_id=last[3] if last else None)


def bad(flood_hz, flood_s):
    # Refused by the gateway, and counted: NaN, beyond full scale, foreign frame.
    imu_w.write(imu([float("nan"), 0.0, 9.81]))
    imu_w.write(imu([1.0e6, 0.0, 9.81]))
    imu_w.write(imu([0.0, 0.0, 9.81], frame="camera"))
    s = scan()
    s.ranges = s.ranges[:100]             # sizes that do not match the angles
    scan_w.write(s)
    s = scan()
    s.angle_increment = -s.angle_increment  # a negative increment
    scan_w.write(s)
    s = scan()
    s.intensities = [1.0] * 7             # intensities of another size
    scan_w.write(s)
    # A flood: flood_hz for flood_s seconds.
    return paced(flood_hz, lambda: imu_w.write(imu(state["acc"])), count=int(flood_hz * flood_s))


threading.Thread(target=publisher, daemon=True).start()
threading.Thread(target=camera, daemon=True).start()
threading.Thread(target=reader, daemon=True).start()
answer(ready=True, pid=os.getpid())

for line in sys.stdin:
    cmd = line.split()
    if not cmd:
        continue
    op, args = cmd[0], cmd[1:]
    if op == "imu":
        with lock:
            state["imu_hz"] = float(args[0])
            if len(args) > 1:
                state["acc"] = [float(x) for x in args[1:4]]
        answer(ok=True)
    elif op == "scan":
        with lock:
            state["scan"] = args[0] == "on"
            if len(args) > 1:
                state["wall"] = float(args[1])
        answer(ok=True)
    elif op == "camera":
        # camera HZ [FILE]: publish FILE's JPEG at HZ (0: stop).
        with lock:
            state["camera_hz"] = float(args[0])
            if len(args) > 1:
                with open(args[1], "rb") as f:
                    # As a list once: converting 16 kB per frame would starve the IMU's thread.
                    state["jpeg"] = list(f.read())
        answer(ok=True)
    elif op == "frames":
        with lock:
            answer(frames=state["frames"])
    elif op == "badimages":
        with lock:
            hz = state["camera_hz"]
            state["camera_hz"] = 0.0
        time.sleep(0.1)
        n = bad_images()
        with lock:
            state["camera_hz"] = hz
        answer(sent=n)
    elif op == "stats":
        answer(**stats(float(args[0])))
    elif op == "mark":
        # Marked, then the gateway is told to e-stop: the answer is how long
        # until a zero drive and the e-stop Bool arrived.
        t0 = time.monotonic()
        answer(marked=True)
        deadline = t0 + float(args[0])
        zero = flag = None
        while time.monotonic() < deadline and (zero is None or flag is None):
            with lock:
                zero = next((t - t0 for t, sp, _, _ in drives if t >= t0 and sp == 0.0), None)
                flag = next((t - t0 for t, d in estops if t >= t0 and d), None)
            time.sleep(0.0005)
        answer(zero_after=zero, estop_after=flag)
    elif op == "bad":
        answer(flood=bad(float(args[0]), float(args[1])))
    elif op == "estops":
        with lock:
            answer(values=[d for _, d in estops])
    elif op == "quit":
        answer(bye=True)
        break
    else:
        answer(error=f"unknown command {op}")
