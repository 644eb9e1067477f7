// The car's camera: binary JPEG frames from /ws/video, newest first.
//
// Flow control is ours: the gateway sends a frame only while this page has
// credit, and each frame drawn (or dropped for a newer one) gives one back
// with {"type":"shown"}. A slow link or a busy tab so gets fewer frames,
// never a backlog of old ones. One frame of credit, two while the
// WebSocket's round trip is longer than 30 ms (a remote viewer would
// otherwise lose a frame per round trip). Wire format: docs/video.md.

import { token } from './net.js';

const HEADER_LEN = 44;
const MAGIC = 0x31465654; // "TVF1" read as a little-endian u32
const NO_FRAME_MS = 2000; // a camera silent this long is shown as absent
const LOG_CAP = 5000;

// The simulator draws its frame counter as a strip of cells (sim/src/camera.rs):
// cell = width / 40 px; cells 0 white, 1 black, 2..25 the 24 bits MSB first
// (white = 1), 26 even parity, 27 black.
const COUNTER_CELLS = 28;
const COUNTER_BITS = 24;

/** The counter drawn into `ctx`'s image of width `w`, or null if it does not verify. */
export function readCounter(ctx, w) {
  const cell = Math.floor(w / 40);
  if (cell < 2) return null;
  const row = ctx.getImageData(0, Math.floor(cell / 2), cell * COUNTER_CELLS, 1).data;
  const bit = (i) => {
    const x = i * cell + Math.floor(cell / 2);
    const p = x * 4;
    const lum = 0.299 * row[p] + 0.587 * row[p + 1] + 0.114 * row[p + 2];
    return lum >= 128 ? 1 : 0;
  };
  if (bit(0) !== 1 || bit(1) !== 0 || bit(27) !== 0) return null;
  let v = 0, ones = 0;
  for (let i = 0; i < COUNTER_BITS; i++) {
    const b = bit(2 + i);
    v = v * 2 + b;
    ones += b;
  }
  if ((ones + bit(26)) % 2 !== 0) return null;
  return v;
}

export class VideoView {
  /**
   * `box` holds the canvas and the overlays; `stats` gets the per-second
   * figures. With `?videolog` in the page's URL, each displayed frame is
   * logged (counter read back from the pixels, capture and display times)
   * in `window.dashboard.video.log`, for the latency test and benchmark.
   */
  constructor(box, stats, rttMs = () => NaN) {
    this.rttMs = rttMs;
    this.window = 1;
    this.box = box;
    this.canvas = box.querySelector('canvas');
    this.ctx = this.canvas.getContext('2d', { willReadFrequently: true });
    this.none = box.querySelector('.video-none');
    this.age = box.querySelector('.video-age');
    this.statsEl = stats;
    this.ws = null;
    this.attempt = 0;
    this.pending = null;   // {bitmap, header}: decoded, waiting for the next paint
    this.decoding = 0;
    this.lastShownAt = 0;  // performance.now() of the last frame painted
    this.lastCaptureMs = NaN;
    this.status = null;
    this.second = { at: performance.now(), frames: 0, bytes: 0, skipped: 0 };
    this.figures = { fps: 0, kBps: 0, skipped: 0, width: 0, height: 0 };
    this.logging = new URLSearchParams(location.search).has('videolog');
    this.log = [];
    this.counters = { received: 0, shown: 0, dropped: 0, unreadable: 0 };
    this.start();
    setInterval(() => this.tick(), 250);
    const paint = () => { this.paint(); requestAnimationFrame(paint); };
    requestAnimationFrame(paint);
  }

  url() {
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    const t = token.get();
    return `${proto}//${location.host}/ws/video${t ? `?token=${encodeURIComponent(t)}` : ''}`;
  }

  start() {
    let ws;
    try { ws = new WebSocket(this.url()); } catch { this.retry(); return; }
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    ws.onopen = () => { this.attempt = 0; this.window = 1; };
    ws.onmessage = (ev) => {
      if (typeof ev.data === 'string') {
        try {
          const m = JSON.parse(ev.data);
          if (m && m.type === 'status') this.status = m;
        } catch { /* not ours */ }
        return;
      }
      this.onFrame(ev.data);
    };
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.retry();
    };
    ws.onerror = () => {};
  }

  retry() {
    this.attempt += 1;
    const delay = Math.min(5000, 250 * 2 ** Math.min(this.attempt - 1, 5));
    setTimeout(() => this.start(), delay);
  }

  /** Drop the socket (the token changed); it reconnects. */
  restart() {
    if (this.ws) this.ws.close(4000, 'restart');
  }

  ack(seq) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify({ type: 'shown', seq }));
  }

  onFrame(buf) {
    if (buf.byteLength < HEADER_LEN) return;
    const dv = new DataView(buf);
    if (dv.getUint32(0, true) !== MAGIC) return;
    const u64 = (o) => dv.getUint32(o, true) + dv.getUint32(o + 4, true) * 4294967296;
    const header = {
      seq: u64(4), id: u64(12), captureUs: u64(20), sentUs: u64(28),
      width: dv.getUint16(36, true), height: dv.getUint16(38, true), skipped: dv.getUint32(40, true),
      bytes: buf.byteLength, receivedMs: performance.timeOrigin + performance.now(),
    };
    this.counters.received += 1;
    this.second.frames += 1;
    this.second.bytes += buf.byteLength;
    this.second.skipped += header.skipped;
    this.decoding += 1;
    createImageBitmap(new Blob([new Uint8Array(buf, HEADER_LEN)], { type: 'image/jpeg' }))
      .then((bitmap) => {
        // A newer frame decoded first wins; this one is given back unseen.
        if (this.pending && this.pending.header.seq > header.seq) {
          bitmap.close();
          this.counters.dropped += 1;
          this.ack(header.seq);
          return;
        }
        if (this.pending) {
          this.pending.bitmap.close();
          this.counters.dropped += 1;
          this.ack(this.pending.header.seq);
        }
        this.pending = { bitmap, header };
      })
      .catch(() => { this.counters.dropped += 1; this.ack(header.seq); })
      .finally(() => { this.decoding -= 1; });
  }

  /** In an animation frame: draw the newest decoded frame, and give its credit back. */
  paint() {
    const p = this.pending;
    if (!p) return;
    this.pending = null;
    const { bitmap, header } = p;
    if (this.canvas.width !== header.width || this.canvas.height !== header.height) {
      this.canvas.width = header.width;
      this.canvas.height = header.height;
      // A 16:9 camera is shown 16:9, not stretched to the panel's default 4:3.
      this.canvas.style.aspectRatio = `${header.width} / ${header.height}`;
    }
    this.ctx.drawImage(bitmap, 0, 0);
    bitmap.close();
    const shownMs = performance.timeOrigin + performance.now();
    this.ack(header.seq);
    this.counters.shown += 1;
    this.lastShownAt = performance.now();
    this.lastCaptureMs = header.captureUs / 1000;
    this.figures.width = header.width;
    this.figures.height = header.height;
    this.showAge(shownMs - this.lastCaptureMs);
    if (this.logging) {
      const counter = readCounter(this.ctx, header.width);
      if (counter === null) this.counters.unreadable += 1;
      if (this.log.length >= LOG_CAP) this.log.shift();
      this.log.push({
        seq: header.seq, id: header.id, counter, capture_us: header.captureUs, sent_us: header.sentUs,
        received_ms: header.receivedMs, shown_ms: shownMs, bytes: header.bytes, skipped: header.skipped,
      });
    }
  }

  showAge(ms) {
    let text = '—';
    if (Number.isFinite(ms)) text = ms < 1000 ? `${Math.round(ms)} ms` : `${(ms / 1000).toFixed(1)} s`;
    this.age.textContent = `age ${text}`;
    this.age.classList.toggle('old', ms > 500);
  }

  /** Two frames of credit over a long round trip, one otherwise (with hysteresis). */
  adaptWindow() {
    const rtt = this.rttMs();
    let want = this.window;
    if (rtt > 30) want = 2;
    else if (rtt < 15) want = 1;
    if (want !== this.window && this.ws && this.ws.readyState === WebSocket.OPEN) {
      this.ws.send(JSON.stringify({ type: 'window', frames: want }));
      this.window = want;
    }
  }

  tick() {
    this.adaptWindow();
    const now = performance.now();
    const s = this.second;
    if (now - s.at >= 1000) {
      const dt = (now - s.at) / 1000;
      this.figures.fps = s.frames / dt;
      this.figures.kBps = s.bytes / dt / 1000;
      this.figures.skipped = s.skipped;
      this.second = { at: now, frames: 0, bytes: 0, skipped: 0 };
    }
    const silent = !this.lastShownAt || now - this.lastShownAt > NO_FRAME_MS;
    const absent = silent && !(this.status && this.status.camera);
    this.box.classList.toggle('absent', silent);
    this.none.hidden = !silent;
    this.none.textContent = !this.ws ? 'no camera (video link down)' : absent ? 'no camera' : 'waiting for frames…';
    if (silent && Number.isFinite(this.lastCaptureMs)) {
      this.showAge(performance.timeOrigin + now - this.lastCaptureMs);
    }
    const st = this.status || {};
    const warn = document.getElementById('video-publisher');
    if (warn) {
      // Whose frames these are; another publisher on the topic is someone
      // else's picture (a frozen or forged one), refused but worth knowing.
      warn.hidden = !st.other_publisher;
      warn.textContent = st.other_publisher
        ? `⚠ another publisher on the camera topic: ${st.other_publisher} (its frames are refused; shown: ${st.publisher || 'none'})`
        : '';
    }
    const f = this.figures;
    const from = st.publisher ? ` · from ${st.publisher}` : '';
    this.statsEl.textContent = silent
      ? (this.status && this.status.source ? `source: ${this.status.source}` : 'no camera source')
      : `${f.width}×${f.height} · ${f.fps.toFixed(0)} fps · ${f.kBps.toFixed(0)} kB/s · ${f.skipped} skipped/s · credit ${this.window}${from}`;
  }
}
