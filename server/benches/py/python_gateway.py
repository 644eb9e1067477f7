"""The Python way: the gateway a lab would write, for `estop_tail`'s comparison.

An aiohttp app and a 100 Hz asyncio loop that sends the car its command
over UDP, speaking the authenticated vehicle link (docs/protocols/vehicle.md,
version 2) with nothing but the standard library's `hmac` and `struct`.
`POST /api/estop` sets a flag and sends the stop at once from the handler
(as our gateway does); `POST /api/estop/reset` clears it. Everything runs on
one event loop at normal priority, as such a gateway would.

    python python_gateway.py --car 127.0.0.1:PORT --key vehicle.key

prints `listening on http://ADDR` once it serves, then runs until stdin closes.
"""

import argparse
import asyncio
import hashlib
import hmac
import os
import struct
import sys
import time

from aiohttp import web

VERSION = 2
HELLO, WELCOME, COMMAND, TELEMETRY = 0x10, 0x11, 0x01, 0x81
CMD_ESTOP = 0x01
# "HT", version, type, link id, session, seq, time_us: 21 bytes, little-endian.
HEADER = struct.Struct("<2sBBBIIQ")
TAG = 16


def mac(key, data):
    return hmac.new(key, data, hashlib.sha256).digest()


class Link(asyncio.DatagramProtocol):
    """The gateway's end: handshake, then commands at the loop's rate."""

    def __init__(self, key, car, link_id=0):
        self.key, self.car, self.link_id = key, car, link_id
        self.epoch = time.monotonic()
        self.nonce = os.urandom(16)
        self.hs_seq = 0
        self.session = None
        self.k_g2c = self.k_c2g = None
        self.seq = 0
        self.estop = False
        self.telemetry_at = None
        self.transport = None

    def connection_made(self, transport):
        self.transport = transport

    def frame(self, typ, session, seq, payload, key):
        t_us = int((time.monotonic() - self.epoch) * 1e6)
        body = HEADER.pack(b"HT", VERSION, typ, self.link_id, session, seq, t_us) + payload
        return body + mac(key, body)[:TAG]

    def hello(self):
        self.hs_seq += 1
        self.transport.sendto(self.frame(HELLO, 0, self.hs_seq, self.nonce, self.key), self.car)

    def datagram_received(self, data, addr):
        if addr != self.car or len(data) < HEADER.size + TAG or data[:3] != b"HT\x02":
            return
        body, tag = data[:-TAG], data[-TAG:]
        typ = data[3]
        if typ == WELCOME and self.session is None:
            if not hmac.compare_digest(mac(self.key, body)[:TAG], tag):
                return
            nonce_g, nonce_c = body[21:37], body[37:53]
            if nonce_g != self.nonce:
                return
            m = bytes([self.link_id]) + nonce_g + nonce_c
            self.session = int.from_bytes(mac(self.key, b"sid" + m)[:4], "little") or 1
            self.k_g2c = mac(self.key, b"g2c" + m)
            self.k_c2g = mac(self.key, b"c2g" + m)
        elif typ == TELEMETRY and self.k_c2g is not None:
            if hmac.compare_digest(mac(self.k_c2g, body)[:TAG], tag):
                self.telemetry_at = time.monotonic()

    def send_command(self, speed=0.0, steer=0.0):
        if self.session is None:
            return
        flags = 0
        if self.estop:
            speed, steer, flags = 0.0, 0.0, CMD_ESTOP
        self.seq += 1
        payload = struct.pack("<ffB", speed, steer, flags)
        self.transport.sendto(
            self.frame(COMMAND, self.session, self.seq, payload, self.k_g2c), self.car
        )


async def control_loop(link):
    """100 Hz: what the car is told, resent every period."""
    period = 0.01
    next_t = time.monotonic()
    while True:
        if link.session is None:
            link.hello()
        else:
            link.send_command(0.0, 0.0)
        next_t += period
        await asyncio.sleep(max(0.0, next_t - time.monotonic()))


async def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--car", required=True)
    ap.add_argument("--key", required=True)
    ap.add_argument("--bind", default="127.0.0.1:0")
    a = ap.parse_args()
    with open(a.key, encoding="ascii") as f:
        key = bytes.fromhex(f.read().strip())
    host, port = a.car.rsplit(":", 1)
    loop = asyncio.get_running_loop()
    _, link = await loop.create_datagram_endpoint(
        lambda: Link(key, (host, int(port))), local_addr=("127.0.0.1", 0)
    )

    async def estop(_request):
        link.estop = True
        link.send_command()
        return web.json_response({"estop": True})

    async def reset(_request):
        link.estop = False
        return web.json_response({"estop": False})

    async def health(_request):
        up = link.telemetry_at is not None and time.monotonic() - link.telemetry_at < 0.2
        return web.json_response({"vehicle_link": "up" if up else "down"})

    app = web.Application()
    app.add_routes(
        [
            web.post("/api/estop", estop),
            web.post("/api/estop/reset", reset),
            web.get("/api/health", health),
        ]
    )
    runner = web.AppRunner(app, access_log=None)
    await runner.setup()
    bhost, bport = a.bind.rsplit(":", 1)
    site = web.TCPSite(runner, bhost, int(bport))
    await site.start()
    addr = site._server.sockets[0].getsockname()
    print(f"listening on http://{addr[0]}:{addr[1]}", flush=True)
    ticker = asyncio.create_task(control_loop(link))
    # Until the bench closes our stdin.
    await loop.run_in_executor(None, sys.stdin.read)
    ticker.cancel()
    await runner.cleanup()


if __name__ == "__main__":
    asyncio.run(main())
