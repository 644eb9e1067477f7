// Tuning: mode switches and every gain as slider + number field. The server
// is the authority: each change is a PUT, the fields then show what it
// accepted, and a 422 puts its reason next to the field it names.
//
// While a value is being edited, the row shows the gateway's prediction
// (POST /api/whatif): where the car would stop if the operator let go now,
// with the candidate and with the current gains. A candidate predicted not
// to settle is marked, and Enter must be pressed a second time to apply it.

import { api, errorText } from './net.js';

/**
 * `command(of, wsMessage, method, path, body)` sends a command over the
 * WebSocket when it is up (so the page is one operator for the lease), else
 * over REST; resolves `{ok, status, body}`.
 */

// Labels and slider ranges. The ranges mirror control-core's Gains::RANGES so
// the slider covers the safe range; the number field accepts anything, and
// the server decides.
const META = {
  kp: { label: 'K<sub>p</sub>', unit: 'N/m', min: 0, max: 500, step: 0.5, group: 'home spring (eq 13)' },
  kd: { label: 'K<sub>d</sub>', unit: 'N·s/m', min: 0, max: 50, step: 0.1 },
  accel: { label: ['A<sub>x</sub>', 'A<sub>y</sub>', 'A<sub>z</sub>'], unit: 'N/(m/s²)', min: 0, max: 50, step: 0.1, group: 'acceleration feedback (eq 9)', perG: true },
  obstacle_k: { label: 'D', unit: 'N/m', min: 0, max: 500, step: 0.5, group: 'obstacle spring (eq 12)' },
  obstacle_threshold_m: { label: 'd<sub>th</sub>', unit: 'm', min: 0.02, max: 5, step: 0.01 },
  alpha: { label: 'α', unit: 'rad/rad', min: 0, max: 5, step: 0.01, group: 'mapping (eqs 5–7)' },
  beta: { label: 'β', unit: 'm/s/rad', min: 0, max: 20, step: 0.05 },
  beta_r: { label: 'β<sub>r</sub>', unit: 'm/s/m', min: 0, max: 200, step: 0.5 },
  dead_band: { label: 'dead band', unit: 'rad|m', min: 0, max: 0.3, step: 0.001 },
  v_max: { label: 'v<sub>max</sub>', unit: 'm/s', min: 0, max: 10, step: 0.05, group: 'limits' },
  steer_max: { label: 'steer<sub>max</sub>', unit: 'rad', min: 0, max: 0.7, step: 0.005 },
  v_rate: { label: 'v rate', unit: 'm/s²', min: 0.1, max: 50, step: 0.1 },
  kf: { label: 'K<sub>f</sub>', unit: 'N·m·s/rad', min: 0, max: 0.01, step: 0.0001, group: 'feed-forward (eq 8)' },
};

// Standard gravity: the gateway's A is N per m/s²; an IMU that reads in g
// (the paper's Phidgets) makes it N per g, shown beside it.
const G0 = 9.80665;

const SEND_EVERY_MS = 120; // slider drags are sent at most this often
const PREDICT_AFTER_MS = 250; // a prediction is asked for once editing pauses this long

function fmtNum(v, digits) {
  return typeof v === 'number' && Number.isFinite(v) ? v.toFixed(digits) : '—';
}

/** One prediction in words: "stops in 0.42 m, 1.3 s" or "does not settle". */
function outcome(p) {
  if (!p || typeof p !== 'object') return '—';
  return p.converged
    ? `stops in ${fmtNum(p.stop_distance_m, 2)} m, ${fmtNum(p.settle_time_s, 1)} s`
    : `does not settle (${fmtNum(p.stop_distance_m, 2)} m and counting)`;
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
}

function decimals(step) {
  const s = String(step);
  return s.includes('.') ? s.split('.')[1].length : 0;
}

export class Tuning {
  constructor(gainsForm, modeForm, modeError, log, command) {
    this.command = command;
    this.form = gainsForm;
    this.modeForm = modeForm;
    this.modeError = modeError;
    this.log = log;
    this.gains = null;  // last accepted gain set
    this.mode = null;   // last accepted mode
    this.rows = new Map(); // field name ("kp", "accel[1]") → row
    this.modeBusy = 0;
    this.nSensors = null;
    this.predicting = false; // one prediction in flight at a time
    this.predictNext = null; // the newest one asked for meanwhile: [row, value]
    modeForm.addEventListener('change', (e) => this.onModeChange(e));
  }

  async load() {
    const res = await api('GET', '/api/gains');
    if (res.ok && res.body) this.accept(res.body);
    return res.ok;
  }

  /** Hide per-sensor thresholds the car does not have. */
  setSensorCount(n) {
    if (n === this.nSensors) return;
    this.nSensors = n;
    for (const [name, row] of this.rows) {
      const m = /^obstacle_threshold_m\[(\d+)\]$/.exec(name);
      if (m) row.el.hidden = Number(m[1]) >= n;
    }
  }

  build(gains) {
    this.form.textContent = '';
    this.rows.clear();
    // Known gains in a meaningful order (the server may sort its keys), then any others.
    const keys = [...Object.keys(META).filter((k) => k in gains), ...Object.keys(gains).filter((k) => !(k in META))];
    for (const key of keys) {
      const value = gains[key];
      const meta = META[key] || { label: escapeHtml(key), unit: '', min: 0, max: Math.max(1, Math.abs(Number(value) || 0) * 2), step: 0.01 };
      if (meta.group) {
        const g = document.createElement('div');
        g.className = 'gain-group';
        g.textContent = meta.group;
        this.form.appendChild(g);
      }
      if (Array.isArray(value)) {
        value.forEach((_, i) => {
          const label = Array.isArray(meta.label) ? meta.label[i] : `${meta.label}[${i}]`;
          this.addRow(`${key}[${i}]`, key, i, label, meta);
        });
      } else if (typeof value === 'number') {
        this.addRow(key, key, null, meta.label, meta);
      }
    }
    if (this.nSensors !== null) { const n = this.nSensors; this.nSensors = null; this.setSensorCount(n); }
  }

  addRow(name, key, index, label, meta) {
    const el = document.createElement('div');
    el.className = 'gain';
    el.dataset.field = name;
    el.innerHTML = `<label class="name"></label><input type="range"><input type="number" inputmode="decimal"><div class="err" role="alert"></div><div class="whatif" aria-live="polite"></div>`;
    const nameEl = el.querySelector('.name');
    nameEl.innerHTML = `${label} <small></small>`;
    nameEl.querySelector('small').textContent = meta.unit;
    let alt = null;
    if (meta.perG) {
      alt = document.createElement('small');
      alt.className = 'alt-unit';
      alt.title = 'the same gain in N per g (× 9.80665)';
      nameEl.appendChild(alt);
    }
    nameEl.title = name;
    const slider = el.querySelector('input[type=range]');
    const number = el.querySelector('input[type=number]');
    const id = `gain-${name.replace(/[^a-z0-9_]/gi, '-')}`;
    number.id = id;
    nameEl.htmlFor = id;
    slider.min = meta.min; slider.max = meta.max; slider.step = meta.step;
    slider.setAttribute('aria-label', name);
    number.step = 'any';
    const row = { el, key, index, slider, number, alt, err: el.querySelector('.err'), whatif: el.querySelector('.whatif'), digits: Math.max(2, decimals(meta.step)), timer: 0, lastSent: 0, sentText: '', sentAt: -Infinity, predictTimer: 0, prediction: null, confirmValue: null };
    slider.addEventListener('input', () => {
      number.value = slider.value;
      this.showAlt(row, Number(slider.value));
      this.schedule(row);
      this.schedulePredict(row, Number(slider.value));
    });
    number.addEventListener('input', () => {
      const text = number.value.trim();
      if (text !== '' && Number.isFinite(Number(text))) this.schedulePredict(row, Number(text));
    });
    slider.addEventListener('change', () => this.send(row, Number(slider.value)));
    // Enter always sends, even the same value again (say, after entering the
    // token); leaving a changed field sends too.
    number.addEventListener('keydown', (e) => {
      if (e.key === 'Enter') { e.preventDefault(); this.sendTyped(row); }
    });
    number.addEventListener('change', () => {
      if (row.number.value.trim() === row.sentText && performance.now() - row.sentAt < 1000) return;
      this.sendTyped(row);
    });
    this.rows.set(name, row);
    this.form.appendChild(el);
  }

  /** The N-per-g reading beside an acceleration gain. */
  showAlt(row, v) {
    if (row.alt) row.alt.textContent = Number.isFinite(v) ? ` = ${(v * G0).toFixed(1)} N/g` : '';
  }

  schedule(row) {
    const now = performance.now();
    clearTimeout(row.timer);
    const wait = Math.max(0, row.lastSent + SEND_EVERY_MS - now);
    row.el.classList.add('pending');
    row.timer = setTimeout(() => this.send(row, Number(row.slider.value)), wait);
  }

  sendTyped(row) {
    const text = row.number.value.trim();
    row.sentText = text;
    row.sentAt = performance.now();
    const v = Number(text);
    if (text === '' || !Number.isFinite(v)) {
      row.el.classList.add('invalid');
      row.err.textContent = `not a number; the server still has ${this.accepted(row)}`;
      return;
    }
    // Predicted not to settle: the first Enter only warns, the second applies.
    const p = row.prediction;
    if (p && p.value === v && !p.converged && row.confirmValue !== v) {
      row.confirmValue = v;
      row.el.classList.add('confirm');
      row.err.textContent = `predicted not to settle if let go now — press Enter again to apply ${v} anyway`;
      return;
    }
    row.confirmValue = null;
    row.el.classList.remove('confirm');
    this.send(row, v);
  }

  /** The partial gain object that sets `row` to `value`. */
  bodyFor(row, value) {
    if (row.index === null) return { [row.key]: value };
    const arr = this.gains[row.key].slice();
    arr[row.index] = value;
    return { [row.key]: arr };
  }

  schedulePredict(row, value) {
    clearTimeout(row.predictTimer);
    row.predictTimer = setTimeout(() => this.predict(row, value), PREDICT_AFTER_MS);
  }

  /** Ask the gateway what `value` would do; show it with the current gains' outcome. */
  async predict(row, value) {
    if (!this.gains || !Number.isFinite(value)) return;
    if (this.predicting) { this.predictNext = [row, value]; return; }
    this.predicting = true;
    row.el.classList.add('predicting');
    try {
      const res = await api('POST', '/api/whatif', { gains: this.bodyFor(row, value) }, 15000);
      row.el.classList.remove('predicting');
      if (!res.ok || !res.body) {
        row.prediction = null;
        row.whatif.className = 'whatif';
        row.whatif.textContent = `no prediction: ${errorText(res)}`;
        return;
      }
      const p = res.body;
      row.prediction = { value, converged: !!p.converged };
      if (row.confirmValue !== null && row.confirmValue !== value) row.confirmValue = null;
      row.whatif.className = `whatif ${p.converged ? 'settles' : 'diverges'}`;
      row.whatif.textContent = `let go now: ${value} → ${outcome(p)}; now (${this.accepted(row)}) → ${outcome(p.current)}`;
      row.whatif.title = p.last_10s
        ? `over the last ${fmtNum(p.last_10s.input_s, 1)} s of input, then let go: ${outcome(p.last_10s.candidate)} (now: ${outcome(p.last_10s.current)})`
        : '';
    } finally {
      this.predicting = false;
      const next = this.predictNext;
      this.predictNext = null;
      if (next) this.predict(next[0], next[1]);
    }
  }

  accepted(row) {
    if (!this.gains) return '—';
    const v = row.index === null ? this.gains[row.key] : this.gains[row.key][row.index];
    return typeof v === 'number' ? String(+v.toPrecision(6)) : '—';
  }

  async send(row, value) {
    clearTimeout(row.timer);
    row.lastSent = performance.now();
    if (!this.gains) return;
    let body;
    if (row.index === null) body = { [row.key]: value };
    else {
      const arr = this.gains[row.key].slice();
      arr[row.index] = value;
      body = { [row.key]: arr };
    }
    row.el.classList.add('pending');
    const res = await this.command('set_gains', { type: 'set_gains', gains: body }, 'PUT', '/api/gains', body);
    row.el.classList.remove('pending');
    if (res.ok && res.body) {
      this.clearErrors();
      this.accept(res.body.type === 'ack' ? res.body.gains : res.body);
      row.prediction = null;
      row.whatif.className = 'whatif';
      row.whatif.textContent = '';
      row.el.classList.add('saved');
      setTimeout(() => row.el.classList.remove('saved'), 800);
      return;
    }
    this.showError(row, res, value);
  }

  showError(row, res, value) {
    const reason = errorText(res);
    // The server names the field ("kp", "accel[1]"), in `field` or in a list.
    const targets = new Set();
    const b = res.body || {};
    const named = [];
    if (typeof b.field === 'string') named.push(b.field);
    for (const list of [b.errors, b.fields]) {
      if (Array.isArray(list)) for (const e of list) if (e && typeof e.field === 'string') named.push(e.field);
    }
    for (const n of named) {
      if (this.rows.has(n)) targets.add(this.rows.get(n));
      else if (n === row.key) targets.add(row);
    }
    if (!targets.size) targets.add(row);
    for (const r of targets) {
      r.el.classList.add('invalid');
      const detail = Array.isArray(b.errors) && b.errors.length > 1
        ? b.errors.map((e) => `${e.field}: ${e.reason || e.error || ''}`).join('; ')
        : reason;
      r.err.textContent = `refused: ${detail} — the server still has ${this.accepted(r)}`;
    }
    // The slider shows what the server has; the number keeps the refused value.
    row.slider.value = this.acceptedNumber(row);
    row.number.value = String(value);
    this.log('gains', `refused ${row.el.dataset.field} = ${value}: ${reason}`, 'bad');
  }

  acceptedNumber(row) {
    const v = row.index === null ? this.gains[row.key] : this.gains[row.key][row.index];
    return typeof v === 'number' ? v : 0;
  }

  clearErrors() {
    for (const r of this.rows.values()) {
      r.el.classList.remove('invalid', 'confirm');
      r.err.textContent = '';
    }
  }

  /** Show a gain set the server accepted (its answer, or a fresh GET). */
  accept(gains) {
    if (typeof gains !== 'object' || gains === null) return;
    const inner = gains.gains && typeof gains.gains === 'object' ? gains.gains : gains;
    const shape = (g) => Object.entries(g).map(([k, v]) => `${k}:${Array.isArray(v) ? v.length : typeof v}`).join(',');
    if (!this.gains || shape(this.gains) !== shape(inner)) this.build(inner);
    this.gains = inner;
    for (const row of this.rows.values()) {
      const v = this.acceptedNumber(row);
      const focused = document.activeElement === row.number;
      if (!row.el.classList.contains('invalid') && !focused) row.number.value = String(+v.toFixed(row.digits + 2));
      if (document.activeElement !== row.slider) row.slider.value = v;
      this.showAlt(row, v);
    }
  }

  // ---- mode ----

  /** Reflect the accepted mode in the controls (from telemetry or a PUT answer). */
  showMode(mode) {
    if (!mode || this.modeBusy) return;
    const same = this.mode && JSON.stringify(this.mode) === JSON.stringify(mode);
    this.mode = mode;
    if (same) return;
    const f = this.modeForm;
    for (const name of ['mapping', 'drive', 'grip']) {
      for (const input of f.querySelectorAll(`input[name=${name}]`)) {
        input.checked = input.value === mode[name];
        input.parentElement.classList.toggle('on', input.checked);
      }
    }
    const fb = mode.feedback || {};
    for (const name of ['acceleration', 'obstacle', 'homing', 'gravity', 'passivity']) {
      const input = f.querySelector(`input[name=${name}]`);
      if (input) input.checked = !!fb[name];
    }
  }

  async onModeChange(e) {
    if (!this.mode) return;
    const t = e.target;
    const next = JSON.parse(JSON.stringify(this.mode));
    if (t.type === 'radio') next[t.name] = t.value;
    else if (t.type === 'checkbox') next.feedback = { ...next.feedback, [t.name]: t.checked };
    this.modeBusy += 1;
    const res = await this.command('set_mode', { type: 'set_mode', mode: next }, 'PUT', '/api/mode', next);
    this.modeBusy -= 1;
    if (res.ok && res.body) {
      this.modeError.textContent = '';
      this.mode = null;
      this.showMode(res.body.type === 'ack' ? res.body.mode : res.body);
    } else {
      this.modeError.textContent = `refused: ${errorText(res)}`;
      const old = this.mode;
      this.mode = null;
      this.showMode(old);
      this.log('mode', `refused: ${errorText(res)}`, 'bad');
    }
  }
}
