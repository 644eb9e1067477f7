// The dashboard's hand: an on-screen joystick (mouse and touch), the keyboard
// (arrows / WASD) and a gamepad move the handle's target, sent as
// {"type":"hand"} joint offsets from home. Two modes:
// - the simulated hand (--sim-human browser): the grip is a toggle (G, the
//   Grip button, gamepad A), as a hand resting on the simulated arm;
// - the browser input ([input] device = "browser"), where this page IS the
//   handle on a real car: the grip is a dead-man, held only while G or Shift,
//   the on-screen Grip button, or gamepad A / right trigger is held down.
//   While someone else holds the operator lease the page sends nothing.

const SEND_HZ = 30;
const KEY_RATE = 2.5;   // full deflection per second while a key is held
const RETURN_RATE = 4;  // back to centre per second when released
const PAD_DEADZONE = 0.08;
const MIN_SPAN = 0.15;  // rad: full deflection asks for at least this offset
const MAX_SPAN = 0.8;   // rad: and at most this, within the arm's reach

const clampSpan = (v) => Math.min(MAX_SPAN, Math.max(MIN_SPAN, v));

/**
 * The forearm length b, from the home pose the telemetry gives: x0 is
 * forward(q_home) (eq 22), r0 = a·cosθ2 + b·sinθ3 and z0 = a·sinθ2 − b·cosθ3,
 * so b = (r0·sinθ2 − z0·cosθ2) / cos(θ2 − θ3).
 */
export function forearm(home) {
  if (!home || !Array.isArray(home.q_home) || !Array.isArray(home.x0)) return NaN;
  const [, q2, q3] = home.q_home;
  const r0 = Math.hypot(home.x0[0], home.x0[1]), z0 = home.x0[2];
  const d = Math.cos(q2 - q3);
  return Math.abs(d) < 1e-6 ? NaN : (r0 * Math.sin(q2) - z0 * Math.cos(q2)) / d;
}

/**
 * Where the hand puts the handle for a stick deflection `stick` ({x right,
 * y forward}, each within ±1), under the mapping and signs of the telemetry
 * frame `f` (`home.signs`: φ = steer·α·Δθ1, v = speed·β·Δθ3 or speed·β_r·Δr,
 * eqs 5–7). Full deflection asks for the full command. Returns `target`
 * (joint offsets from home, rad, as `{"type":"hand"}` takes them) and `view`
 * ([across, up] on the handle view), or null while the signs are unknown:
 * a hand that does not know which way is forward must not push.
 */
export function handTarget(stick, f, gains) {
  const signs = f && f.home && f.home.signs;
  if (!signs || Math.abs(signs.steer) !== 1 || Math.abs(signs.speed) !== 1) return null;
  const g = gains || {};
  const band = g.dead_band ?? 0.03;
  const spanX = clampSpan(g.alpha > 0 ? band + (g.steer_max ?? 0.35) / g.alpha : 0.5);
  // Steering right is φ < 0: Δθ1 of sign −steer.
  const d1 = -signs.steer * stick.x * spanX;
  if (!(f.mode && f.mode.mapping === 'cylindrical')) {
    const spanY = clampSpan(g.beta > 0 ? band + (g.v_max ?? 2) / g.beta : 0.5);
    // Forward is v > 0: Δθ3 of sign speed.
    return { target: [d1, 0, signs.speed * stick.y * spanY], view: [stick.x * spanX, stick.y * spanY] };
  }
  // Cylindrical (eq 7): forward is Δr of sign speed. With θ2 left at home,
  // Δr = b·(sin(θ3h + Δθ3) − sin θ3h), solved for Δθ3 (home within ±90°).
  const b = forearm(f.home);
  const q3h = f.home.q_home[2];
  if (!(b > 0) || Math.cos(q3h) < 0.1) return null;
  const spanR = g.beta_r > 0 ? band + (g.v_max ?? 2) / g.beta_r : 0.05;
  const dr = signs.speed * stick.y * spanR;
  const s = Math.max(-1, Math.min(1, Math.sin(q3h) + dr / b));
  const d3 = Math.max(-MAX_SPAN, Math.min(MAX_SPAN, Math.asin(s) - q3h));
  const up = signs.speed * b * (Math.sin(q3h + d3) - Math.sin(q3h));
  return { target: [d1, 0, d3], view: [stick.x * spanX, up] };
}

const KEYS = {
  ArrowUp: [0, 1], KeyW: [0, 1],
  ArrowDown: [0, -1], KeyS: [0, -1],
  ArrowLeft: [-1, 0], KeyA: [-1, 0],
  ArrowRight: [1, 0], KeyD: [1, 0],
};

// Gamepad buttons (standard mapping) that hold the grip in browser input:
// A (bottom face button) and the right trigger.
const PAD_GRIP = [0, 7];
const HOLD_KEYS = new Set(['KeyG', 'ShiftLeft', 'ShiftRight']);

function isTyping(el) {
  return el && (el.tagName === 'INPUT' || el.tagName === 'SELECT' || el.tagName === 'TEXTAREA');
}

export class Hand {
  /**
   * @param {(msg: object) => boolean} send
   * @param {() => {frame: object|null, gains: object|null}} context the
   *   newest telemetry frame (mapping, home, signs) and the gains in force
   */
  constructor(root, send, context) {
    this.root = root;
    this.send = send;
    this.context = context;
    this.sent = 0; // hand messages sent since load (diagnostics, tests)
    this.pad = root.querySelector('#joystick');
    this.knob = root.querySelector('#knob');
    this.gripBtn = root.querySelector('#grip');
    this.srcEl = root.querySelector('#hand-src');
    this.targetEl = root.querySelector('#hand-target');
    this.enabled = false;
    this.grip = false;
    this.stick = { x: 0, y: 0 };  // normalised, y forward
    this.drag = null;
    this.keys = new Set();
    this.keyStick = { x: 0, y: 0 };
    this.padButton = false;
    this.deadMan = false;      // browser input: grip held only while a hold is down
    this.holds = new Set();    // what holds the grip now (keys, 'button', 'pad')
    this.readOnly = false;
    this.gamepads = [];
    this.source = 'none';
    this.last = performance.now();
    this.timer = 0;
    this.idleSent = true; // nothing to say until the hand first moves
    this.refusedAt = -Infinity;

    this.gripBtn.addEventListener('click', () => { if (!this.deadMan) this.setGrip(!this.grip); });
    // Browser input: the on-screen Grip is held while pressed (a finger or the mouse).
    const hold = (on) => (e) => {
      if (!this.deadMan) return;
      e.preventDefault();
      this.setHold('button', on);
    };
    this.gripBtn.addEventListener('pointerdown', hold(true));
    for (const ev of ['pointerup', 'pointercancel', 'pointerleave']) this.gripBtn.addEventListener(ev, hold(false));
    this.pad.addEventListener('pointerdown', (e) => {
      e.preventDefault();
      this.pad.setPointerCapture(e.pointerId);
      this.drag = e.pointerId;
      this.fromPointer(e);
    });
    this.pad.addEventListener('pointermove', (e) => { if (this.drag === e.pointerId) this.fromPointer(e); });
    const end = (e) => { if (this.drag === e.pointerId) { this.drag = null; this.stick = { x: 0, y: 0 }; } };
    this.pad.addEventListener('pointerup', end);
    this.pad.addEventListener('pointercancel', end);
    window.addEventListener('keydown', (e) => {
      if (!this.enabled || isTyping(document.activeElement) || e.ctrlKey || e.metaKey || e.altKey) return;
      if (KEYS[e.code]) { this.keys.add(e.code); e.preventDefault(); }
      else if (this.deadMan && HOLD_KEYS.has(e.code)) this.setHold(e.code, true);
      else if (e.code === 'KeyG' && !e.repeat) this.setGrip(!this.grip);
    });
    window.addEventListener('keyup', (e) => {
      this.keys.delete(e.code);
      if (this.deadMan && HOLD_KEYS.has(e.code)) this.setHold(e.code, false);
    });
    // Letting go of the page is letting go of the handle.
    const release = () => {
      this.keys.clear(); this.holds.clear(); this.drag = null; this.stick = { x: 0, y: 0 }; this.setGrip(false);
    };
    window.addEventListener('blur', release);
    document.addEventListener('visibilitychange', () => { if (document.hidden) release(); });
  }

  /** The gateway refused a hand target: hide the panel if it is not ours to drive. */
  refused(why) {
    if (/only driven|only with|not simulated|--sim-human/.test(why)) {
      this.setGrip(false);
      this.setEnabled(false);
    } else {
      this.refusedAt = performance.now();
      this.targetEl.textContent = `refused: ${why}`;
    }
  }

  setEnabled(on) {
    if (on === this.enabled) return;
    this.enabled = on;
    this.root.hidden = !on;
    clearInterval(this.timer);
    if (on) this.timer = setInterval(() => this.tick(), 1000 / SEND_HZ);
  }

  /**
   * Browser input ([input] device = "browser"): the grip becomes a dead-man
   * (held only while something holds it) and the panel's title says so.
   */
  setDeadMan(on) {
    // Only a change of mode lets go (a reconnect must not drop a held grip).
    if (on === this.deadMan) return;
    this.deadMan = on;
    this.holds.clear();
    this.setGrip(false);
    const title = this.root.querySelector('#hand-title');
    if (title) title.textContent = on ? 'Browser input' : 'Simulated hand';
    const hint = this.root.querySelector('#hand-hint');
    if (hint) {
      hint.textContent = on
        ? 'mouse / touch · arrows / WASD · gamepad left stick · hold G or Shift, Grip, or pad A / RT to drive'
        : 'mouse / touch · arrows / WASD · gamepad · G grip';
    }
  }

  /** One hold of the dead-man grip on or off; the grip is held while any is. */
  setHold(what, on) {
    if (on) this.holds.add(what); else this.holds.delete(what);
    this.setGrip(this.holds.size > 0);
  }

  setGrip(on) {
    if (on !== this.grip) this.idleSent = false;
    this.grip = on;
    this.gripBtn.setAttribute('aria-pressed', String(on));
    this.gripBtn.textContent = on ? 'Grip: HELD' : 'Grip: released';
  }

  fromPointer(e) {
    const r = this.pad.getBoundingClientRect();
    const rad = r.width / 2;
    let x = (e.clientX - r.left - rad) / (rad * 0.8);
    let y = -(e.clientY - r.top - rad) / (rad * 0.8);
    const m = Math.hypot(x, y);
    if (m > 1) { x /= m; y /= m; }
    this.stick = { x, y };
  }

  readGamepad() {
    // Browsers may withhold gamepads outside a secure context (http:// to a
    // LAN address); localhost counts as secure.
    let pads = [];
    try { pads = navigator.getGamepads ? navigator.getGamepads() : []; } catch { pads = []; }
    // Kept for the rumble (one read of the pads per tick: the call is not free).
    this.gamepads = Array.from(pads || []).filter((p) => p && p.connected);
    for (const p of pads) {
      if (!p || !p.connected || p.axes.length < 2) continue;
      const dz = (v) => (Math.abs(v) < PAD_DEADZONE ? 0 : v);
      const down = (i) => !!(p.buttons[i] && (p.buttons[i].pressed || p.buttons[i].value > 0.5));
      if (this.deadMan) {
        const held = PAD_GRIP.some(down);
        if (held !== this.holds.has('pad')) this.setHold('pad', held);
      } else {
        const pressed = down(0);
        if (pressed && !this.padButton) this.setGrip(!this.grip);
        this.padButton = pressed;
      }
      return { x: dz(p.axes[0]), y: -dz(p.axes[1]) };
    }
    // No usable pad (unplugged, out of battery): a grip it held is let go,
    // or the keyboard or the pad on the page would drive with nothing held.
    if (this.holds.has('pad')) this.setHold('pad', false);
    return null;
  }

  tick() {
    const now = performance.now();
    if (this.onTick) this.onTick(now);
    const dt = Math.min(0.1, (now - this.last) / 1000);
    this.last = now;
    // keyboard: ramp towards the held direction, ease back when released
    let kx = 0, ky = 0;
    for (const k of this.keys) { kx += KEYS[k][0]; ky += KEYS[k][1]; }
    const ramp = (cur, want) => {
      const rate = want === 0 ? RETURN_RATE : KEY_RATE;
      const d = want - cur;
      return Math.abs(d) <= rate * dt ? want : cur + Math.sign(d) * rate * dt;
    };
    this.keyStick = { x: ramp(this.keyStick.x, Math.sign(kx)), y: ramp(this.keyStick.y, Math.sign(ky)) };

    let s = { x: 0, y: 0 };
    let source = 'none';
    const pad = this.readGamepad();
    if (this.drag !== null) { s = this.stick; source = 'joystick'; }
    else if (this.keys.size || this.keyStick.x || this.keyStick.y) { s = this.keyStick; source = 'keyboard'; }
    else if (pad && (pad.x || pad.y)) { s = pad; source = 'gamepad'; }
    this.knob.style.transform = `translate(${s.x * 52}px, ${-s.y * 52}px)`;
    const { frame, gains } = this.context();
    const aim = handTarget(s, frame, gains);
    if (source !== this.source) { this.source = source; this.srcEl.textContent = `source: ${source}`; }
    if (!aim) {
      // No telemetry yet, so no signs: which way is forward is unknown.
      this.target = null;
      this.targetEl.textContent = 'waiting for telemetry (mapping signs)';
      return;
    }
    const target = aim.target;
    this.target = aim.view;
    // Browser input: someone else's lease makes this page read-only (the
    // gateway would refuse its targets anyway).
    const lease = frame && frame.lease;
    this.readOnly = this.deadMan && !!(lease && lease.held && !lease.yours);
    if (this.readOnly) {
      this.idleSent = true;
      this.targetEl.textContent = `read-only: ${lease.holder || 'another client'} holds the operator lease`;
      return;
    }
    // Stream while the hand does something (every tick, also while a key is
    // held still: the gateway lets go of a hand silent for 0.5 s); once it
    // rests (released and centred) send one last target and go quiet, so an
    // idle page does not keep the operator lease forever.
    const active = this.grip || s.x !== 0 || s.y !== 0;
    let ok = true;
    if (active || !this.idleSent) {
      ok = this.send({ type: 'hand', target, grip: this.grip });
      if (ok) this.sent += 1;
      this.idleSent = !active && ok;
    }
    if (!(now - this.refusedAt < 3000)) this.targetEl.textContent = `Δθ1 ${target[0].toFixed(2)}  Δθ3 ${target[2].toFixed(2)} rad${ok ? '' : ' (not sent)'}`;
  }
}
