// The force the arm's motors would render, as a gamepad's rumble: the
// obstacle spring F_c (eq 12) on the strong (low-frequency) motor, the
// acceleration term F_a (eq 9) on the weak (high-frequency) one, each as a
// share of the limit the felt force F (eq 17) is clamped to (spec §4;
// telemetry `force_limit`), so full rumble is what would saturate the arm.
// A level meter shows the same two numbers for keyboards and touch screens.
// Sent at 20 Hz (polled from the hand's timer) as effects of 100 ms, so a
// page that stops (closed tab, stalled script) goes quiet within 0.1 s.

export const RUMBLE_HZ = 20;
const EFFECT_MS = 100;
const STALE_MS = 300; // older telemetry than this rumbles nothing

const mag = (v) => (Array.isArray(v) ? Math.hypot(v[0] || 0, v[1] || 0, v[2] || 0) : NaN);
const share = (v, limit) => {
  const m = mag(v) / limit;
  return Number.isFinite(m) ? Math.min(1, Math.max(0, m)) : 0;
};

/**
 * The two motor magnitudes (0…1) for a telemetry frame: strong = |F_c| /
 * force_limit, weak = |F_a| / force_limit; zero for a frame without forces
 * or without a positive limit.
 */
export function rumbleLevels(f) {
  const force = f && f.force;
  const limit = f && f.force_limit;
  if (!force || !(limit > 0)) return { strong: 0, weak: 0 };
  return { strong: share(force.obstacle, limit), weak: share(force.accel, limit) };
}

export class Rumble {
  /**
   * @param {HTMLElement} root the meter and its switch
   * @param {() => {frame: object|null, at: number, active: boolean, pads: Gamepad[]}} context
   *   the newest frame, when it arrived (performance.now()), whether the
   *   hand panel is in use (no rumble for a page that cannot drive), and
   *   the gamepads the hand read last (navigator.getGamepads() is not free)
   */
  constructor(root, context) {
    this.root = root;
    this.context = context;
    this.on = root.querySelector('#rumble-on');
    this.strongEl = root.querySelector('#rumble-strong');
    this.weakEl = root.querySelector('#rumble-weak');
    this.padsEl = root.querySelector('#rumble-pads');
    this.levels = { strong: 0, weak: 0 };
    this.played = 0;      // effects started since load (diagnostics, tests)
    this.quiet = true;    // the last effect sent was silence
    this.padCount = -1;
    this.pct = [-1, -1];
    this.ticks = 0;
    this.on.addEventListener('change', () => { if (!this.on.checked) this.stop(); });
    this.slot = -1;
  }

  /**
   * Called by the hand's own 30 Hz timer (one timer for both: a second one
   * costs a busy page more wake-ups than its work); acts at most at RUMBLE_HZ.
   */
  poll(now) {
    // One effect per 50 ms slot: 20 Hz from a 30 Hz caller.
    const slot = Math.floor(now / (1000 / RUMBLE_HZ));
    if (slot === this.slot) return;
    this.slot = slot;
    this.tick();
  }

  pads() {
    return (this.context().pads || []).filter((p) => p && p.connected && p.vibrationActuator
      && typeof p.vibrationActuator.playEffect === 'function');
  }

  stop() {
    for (const p of this.pads()) {
      const a = p.vibrationActuator;
      try {
        const r = typeof a.reset === 'function' ? a.reset() : a.playEffect('dual-rumble', { duration: 0, strongMagnitude: 0, weakMagnitude: 0 });
        if (r && r.catch) r.catch(() => {});
      } catch { /* a pad that went away */ }
    }
    this.quiet = true;
  }

  tick() {
    const { frame, at, active } = this.context();
    if (!active) return;
    const fresh = frame && performance.now() - at < STALE_MS;
    this.levels = fresh ? rumbleLevels(frame) : { strong: 0, weak: 0 };
    const { strong, weak } = this.levels;
    // Drawn at 10 Hz at most, in steps of 5 %, as a transform on a layer of
    // its own: a repaint of the panel around it at the rumble's rate costs
    // a software-rendered page more than everything else it does.
    this.ticks += 1;
    const pct = [Math.round(strong * 20) * 5, Math.round(weak * 20) * 5];
    if (this.ticks % 2 === 0 && (pct[0] !== this.pct[0] || pct[1] !== this.pct[1])) {
      this.pct = pct;
      this.strongEl.style.transform = `scaleX(${pct[0] / 100})`;
      this.weakEl.style.transform = `scaleX(${pct[1] / 100})`;
    }
    const pads = this.pads();
    if (pads.length !== this.padCount) {
      this.padCount = pads.length;
      this.padsEl.textContent = pads.length ? `${pads.length} pad${pads.length > 1 ? 's' : ''}` : 'no rumble pad';
    }
    if (!this.on.checked || !pads.length) return;
    const silent = strong === 0 && weak === 0;
    // Silence is sent once; the 100 ms effects end by themselves anyway.
    if (silent && this.quiet) return;
    for (const p of pads) {
      try {
        const r = p.vibrationActuator.playEffect('dual-rumble', {
          startDelay: 0, duration: EFFECT_MS, strongMagnitude: strong, weakMagnitude: weak,
        });
        if (r && r.catch) r.catch(() => {});
        this.played += 1;
      } catch { /* a pad that went away */ }
    }
    this.quiet = silent;
  }
}
