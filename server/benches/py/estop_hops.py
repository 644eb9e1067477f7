"""Where an e-stop's time goes: `estop_tail --dump` against `perf sched`.

For every stop the bench dumped (path, N, t0 on CLOCK_MONOTONIC, latency to
the car's kernel receive time), this adds up the time within
[t0, t0 + latency] during which a thread that carries that path was
runnable but not running (woken or preempted, waiting for a CPU), from the
scheduler's own trace. What is left is the work itself and the kernel's
loopback hops. Run, as root, with the bench:

    perf sched record -k CLOCK_MONOTONIC -o /tmp/sched.data -- \\
        cargo bench -p server --bench estop_tail -- --stops 200 --dump /tmp/stops.txt
    perf script -i /tmp/sched.data --ns -F comm,tid,time,event,trace > /tmp/sched.txt
    python3 server/benches/py/estop_hops.py /tmp/stops.txt /tmp/sched.txt

Only the standard library.
"""

import re
import sys
from collections import defaultdict

# The threads that carry each path: the thread names a stop runs on.
CARRIERS = {
    "Rest": ("gateway-io",),
    "Udp": ("estop-udp",),
    "Python": ("python",),
}

SWITCH = re.compile(
    r"prev_comm=(?P<pc>.+?) prev_pid=(?P<pp>\d+) .*?prev_state=(?P<ps>\S+) ==> "
    r"next_comm=(?P<nc>.+?) next_pid=(?P<np>\d+)"
)
WAKEUP = re.compile(r"comm=(?P<c>.+?) pid=(?P<p>\d+) ")
LINE = re.compile(r"^\s*(?P<comm>.+?)\s+(?P<tid>\d+)\s+(?P<time>\d+\.\d+):\s+(?P<event>\S+):\s+(?P<rest>.*)$")


def waits(path):
    """Per thread name prefix: a list of (start, end) ns it was runnable, not running."""
    since = {}  # tid -> runnable since
    names = {}  # tid -> comm
    out = defaultdict(list)
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            m = LINE.match(line)
            if not m:
                continue
            t = int(m["time"].replace(".", ""))
            event, rest = m["event"], m["rest"]
            if event.endswith(("sched_waking", "sched_wakeup", "sched_wakeup_new")):
                w = WAKEUP.search(rest + " ")
                if w:
                    tid = int(w["p"])
                    names[tid] = w["c"]
                    since.setdefault(tid, t)
            elif event.endswith("sched_switch"):
                s = SWITCH.search(rest)
                if not s:
                    continue
                prev, nxt = int(s["pp"]), int(s["np"])
                names[prev], names[nxt] = s["pc"], s["nc"]
                # Preempted while runnable: waiting for a CPU from now on.
                if s["ps"].startswith("R"):
                    since[prev] = t
                else:
                    since.pop(prev, None)
                start = since.pop(nxt, None)
                if start is not None and t > start:
                    out[names[nxt]].append((start, t))
    return out


def union_overlap(intervals, lo, hi):
    """Length of the union of `intervals` (sorted by start) within [lo, hi]."""
    total, cur_s, cur_e = 0, None, None
    for s, e in intervals:
        if e <= lo:
            continue
        if s >= hi:
            break
        s, e = max(s, lo), min(e, hi)
        if cur_e is None or s > cur_e:
            if cur_e is not None:
                total += cur_e - cur_s
            cur_s, cur_e = s, e
        else:
            cur_e = max(cur_e, e)
    if cur_e is not None:
        total += cur_e - cur_s
    return total


def q(values, p):
    v = sorted(values)
    return v[min(len(v) - 1, int(p * len(v)))] if v else 0


def main():
    stops_file, sched_file = sys.argv[1], sys.argv[2]
    by_name = waits(sched_file)
    per_path = {}
    for path, prefixes in CARRIERS.items():
        iv = sorted(i for name, l in by_name.items() if name.startswith(prefixes) for i in l)
        per_path[path] = iv
    rows = defaultdict(list)
    with open(stops_file, encoding="ascii") as f:
        for line in f:
            path, n, t0, lat = line.split()
            t0, lat = int(t0), int(lat)
            w = union_overlap(per_path.get(path, []), t0, t0 + lat)
            rows[(path, int(n))].append((lat, w))
    print("| path | N | stops | latency p50 / p99 / max | waiting for a CPU p50 / p99 / max "
          "| share waiting, slowest 1 % | share waiting, all |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for (path, n), r in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        lats = [l for l, _ in r]
        ws = [w for _, w in r]
        cut = q(lats, 0.99)
        slow = [(l, w) for l, w in r if l >= cut]
        share = sum(w for _, w in slow) / max(1, sum(l for l, _ in slow))
        share_all = sum(ws) / max(1, sum(lats))

        def us(x):
            return f"{x / 1e3:.0f} µs" if x < 1e6 else f"{x / 1e6:.2f} ms"

        print(
            f"| {path} | {n} | {len(r)} | {us(q(lats, .5))} / {us(cut)} / {us(max(lats))} "
            f"| {us(q(ws, .5))} / {us(q(ws, .99))} / {us(max(ws))} | {share:.0%} | {share_all:.0%} |"
        )


if __name__ == "__main__":
    main()
