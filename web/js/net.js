// Talking to the gateway: REST through fetch, telemetry through one WebSocket
// that reconnects by itself with exponential backoff.

const TOKEN_KEY = 'teleop-token';

/** The operator token, kept in sessionStorage (this tab only). */
export const token = {
  get() {
    try { return sessionStorage.getItem(TOKEN_KEY) || ''; } catch { return ''; }
  },
  set(value) {
    try {
      if (value) sessionStorage.setItem(TOKEN_KEY, value);
      else sessionStorage.removeItem(TOKEN_KEY);
    } catch { /* storage disabled: the token lives only in the field */ }
  },
};

/**
 * A REST call. Resolves to `{ok, status, body}`; never throws for HTTP errors,
 * only `{ok: false, status: 0, body: {error}}` when the gateway is unreachable.
 */
export async function api(method, path, body, timeoutMs = 4000) {
  const headers = { Accept: 'application/json' };
  const t = token.get();
  if (t) headers.Authorization = `Bearer ${t}`;
  // The gateway refuses a state-changing request that is not declared JSON
  // (415, so no HTML form can make one), bodyless or not.
  if (body !== undefined || (method !== 'GET' && method !== 'HEAD')) {
    headers['Content-Type'] = 'application/json';
  }
  const ctl = new AbortController();
  const timer = setTimeout(() => ctl.abort(), timeoutMs);
  try {
    const res = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      signal: ctl.signal,
      cache: 'no-store',
    });
    let parsed = null;
    const text = await res.text();
    try { parsed = text ? JSON.parse(text) : null; } catch { parsed = { error: text || res.statusText }; }
    return { ok: res.ok, status: res.status, body: parsed };
  } catch (e) {
    const why = e && e.name === 'AbortError' ? 'timed out' : 'gateway unreachable';
    return { ok: false, status: 0, body: { error: why } };
  } finally {
    clearTimeout(timer);
  }
}

/** The human-readable reason of an error answer. */
export function errorText(res) {
  const b = res.body;
  if (b && typeof b.error === 'string') return b.error;
  if (b && typeof b === 'object') return JSON.stringify(b);
  return `HTTP ${res.status}`;
}

/**
 * The telemetry WebSocket. Calls `onMessage(msg, recvMs)` per JSON frame and
 * `onState({connected, attempt, retryInMs, reason})` on every change.
 */
export class Link {
  constructor(onMessage, onState) {
    this.onMessage = onMessage;
    this.onState = onState;
    this.ws = null;
    this.attempt = 0;
    this.timer = 0;
    this.connected = false;
    this.waiting = new Map(); // "of" → FIFO of resolvers; replies come in order
    this.pingId = 0;
    this.pingSent = new Map(); // id → performance.now() when sent
    this.rttMs = NaN;          // last WebSocket round trip (ping → pong)
  }

  /**
   * Send {"type":"ping","id":n}; the gateway's pong (queued behind this
   * client's telemetry, like any reply) sets `rttMs`. Pings unanswered for
   * 5 s are forgotten, and the figure is void.
   */
  ping() {
    const now = performance.now();
    for (const [id, t] of this.pingSent) if (now - t > 5000) { this.pingSent.delete(id); this.rttMs = NaN; }
    const id = ++this.pingId;
    if (this.send({ type: 'ping', id })) this.pingSent.set(id, now);
  }

  url() {
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    return `${proto}//${location.host}/ws`;
  }

  start() {
    clearTimeout(this.timer);
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch (e) {
      this.retry(String(e));
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.attempt = 0;
      this.connected = true;
      const t = token.get();
      if (t) ws.send(JSON.stringify({ type: 'auth', token: t }));
      this.onState({ connected: true, attempt: 0, retryInMs: 0, reason: '' });
    };
    ws.onmessage = (ev) => {
      const now = performance.now();
      if (typeof ev.data !== 'string') return;
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      if (!msg || typeof msg !== 'object') return;
      if (msg.type === 'pong') {
        const sent = this.pingSent.get(msg.id);
        if (sent !== undefined) { this.pingSent.delete(msg.id); this.rttMs = now - sent; }
        return;
      }
      if ((msg.type === 'ack' || msg.type === 'error') && typeof msg.of === 'string') {
        const queue = this.waiting.get(msg.of);
        const pending = queue && queue.shift();
        if (pending) { clearTimeout(pending.timer); pending.resolve(msg); }
      }
      this.onMessage(msg, now);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.connected = false;
      this.pingSent.clear();
      this.rttMs = NaN;
      this.failWaiting('connection lost before the gateway answered');
      this.retry(ev.reason || (ev.code === 1006 ? 'connection dropped' : `closed (${ev.code})`));
    };
    ws.onerror = () => { /* onclose follows and schedules the retry */ };
  }

  /** Exponential backoff: 0.25 s doubling up to 5 s, with ±20 % jitter. */
  retry(reason) {
    this.attempt += 1;
    const base = Math.min(5000, 250 * 2 ** Math.min(this.attempt - 1, 5));
    const delay = Math.round(base * (0.8 + 0.4 * Math.random()));
    this.onState({ connected: false, attempt: this.attempt, retryInMs: delay, reason });
    this.timer = setTimeout(() => this.start(), delay);
  }

  /** Drop the current socket (e.g. after the token changed); it reconnects. */
  restart() {
    if (this.ws) this.ws.close(4000, 'restart');
    else this.start();
  }

  failWaiting(why) {
    for (const queue of this.waiting.values()) {
      for (const p of queue.splice(0)) { clearTimeout(p.timer); p.resolve({ type: 'error', of: p.of, error: why }); }
    }
  }

  /**
   * Send a command and wait for its `ack` or `error` (matched by `of`, in
   * order). Resolves `{ok, body}` like `api()`; never rejects.
   */
  request(of, msg, timeoutMs = 3000) {
    return new Promise((resolve) => {
      if (!this.send(msg)) {
        resolve({ ok: false, status: 0, body: { error: 'not connected' } });
        return;
      }
      const queue = this.waiting.get(of) || [];
      this.waiting.set(of, queue);
      const p = { of, resolve: null, timer: 0 };
      p.resolve = (reply) => resolve({ ok: reply.type === 'ack', status: reply.type === 'ack' ? 200 : 0, body: reply });
      p.timer = setTimeout(() => {
        const i = queue.indexOf(p);
        if (i >= 0) queue.splice(i, 1);
        resolve({ ok: false, status: 0, body: { error: 'no answer from the gateway' } });
      }, timeoutMs);
      queue.push(p);
    });
  }

  /** Send a JSON message; false when not connected. */
  send(msg) {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
    // A slow link must not queue hand targets without bound.
    if (msg.type === 'hand' && this.ws.bufferedAmount > 4096) return false;
    this.ws.send(JSON.stringify(msg));
    return true;
  }
}
