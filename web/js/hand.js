// The simulated hand (--sim-human browser): an on-screen joystick (mouse and
// touch), the keyboard (arrows / WASD) and a gamepad move the handle's target,
// sent as {"type":"hand"} joint offsets from home, with a grip toggle.

const SEND_HZ = 30;
const KEY_RATE = 2.5;   // full deflection per second while a key is held
const RETURN_RATE = 4;  // back to centre per second when released
const PAD_DEADZONE = 0.08;

const KEYS = {
  ArrowUp: [0, 1], KeyW: [0, 1],
  ArrowDown: [0, -1], KeyS: [0, -1],
  ArrowLeft: [-1, 0], KeyA: [-1, 0],
  ArrowRight: [1, 0], KeyD: [1, 0],
};

function isTyping(el) {
  return el && (el.tagName === 'INPUT' || el.tagName === 'SELECT' || el.tagName === 'TEXTAREA');
}

export class Hand {
  /**
   * @param {(msg: object) => boolean} send
   * @param {() => {x: number, y: number}} spans full-deflection offsets, rad
   */
  constructor(root, send, spans) {
    this.root = root;
    this.send = send;
    this.spans = spans;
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
    this.source = 'none';
    this.last = performance.now();
    this.timer = 0;
    this.idleSent = true; // nothing to say until the hand first moves
    this.refusedAt = -Infinity;

    this.gripBtn.addEventListener('click', () => this.setGrip(!this.grip));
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
      else if (e.code === 'KeyG' && !e.repeat) this.setGrip(!this.grip);
    });
    window.addEventListener('keyup', (e) => this.keys.delete(e.code));
    // Letting go of the page is letting go of the handle.
    const release = () => { this.keys.clear(); this.drag = null; this.stick = { x: 0, y: 0 }; this.setGrip(false); };
    window.addEventListener('blur', release);
    document.addEventListener('visibilitychange', () => { if (document.hidden) release(); });
  }

  /** The gateway refused a hand target: hide the panel if it is not ours to drive. */
  refused(why) {
    if (/only driven|not simulated|--sim-human/.test(why)) {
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
    for (const p of pads) {
      if (!p || !p.connected || p.axes.length < 2) continue;
      const dz = (v) => (Math.abs(v) < PAD_DEADZONE ? 0 : v);
      const pressed = !!(p.buttons[0] && p.buttons[0].pressed);
      if (pressed && !this.padButton) this.setGrip(!this.grip);
      this.padButton = pressed;
      return { x: dz(p.axes[0]), y: -dz(p.axes[1]) };
    }
    return null;
  }

  tick() {
    const now = performance.now();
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
    const span = this.spans();
    // right steers right (+Δθ1); forward is −Δθ3 (eq 5: v = −β·Δθ3)
    const target = [s.x * span.x, 0, -s.y * span.y];
    this.target = [target[0], -target[2]];
    // Stream while the hand does something; once it rests (released and
    // centred) send one last target and go quiet, so an idle page does not
    // keep the operator lease forever.
    const active = this.grip || s.x !== 0 || s.y !== 0;
    let ok = true;
    if (active || !this.idleSent) {
      ok = this.send({ type: 'hand', target, grip: this.grip });
      this.idleSent = !active && ok;
    }
    if (source !== this.source) { this.source = source; this.srcEl.textContent = `source: ${source}`; }
    if (!(now - this.refusedAt < 3000)) this.targetEl.textContent = `Δθ1 ${target[0].toFixed(2)}  Δθ3 ${target[2].toFixed(2)} rad${ok ? '' : ' (not sent)'}`;
  }
}
