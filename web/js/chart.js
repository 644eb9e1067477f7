// Strip charts on canvas: the last N seconds of a SeriesSet, redrawn on demand.

import { SeriesSet } from './ring.js';
import { Surface, niceStep, fmt } from './canvas.js';

/** One strip chart with its title, unit, legend and a fixed-size history. */
export class StripChart {
  /**
   * @param {HTMLElement} parent where the chart is appended
   * @param {{title: string, unit: string, series: {name: string, colour: string}[],
   *          capacity: number, minSpan?: number, digits?: number}} opts
   */
  constructor(parent, opts) {
    this.opts = opts;
    this.data = new SeriesSet(opts.capacity, opts.series.length);
    const root = document.createElement('div');
    root.className = 'chart';
    const title = document.createElement('div');
    title.className = 'title';
    title.innerHTML = `<b></b><span class="unit"></span>`;
    title.querySelector('b').textContent = opts.title;
    title.querySelector('.unit').textContent = opts.unit;
    this.values = opts.series.map((s) => {
      const key = document.createElement('span');
      key.className = 'key';
      key.innerHTML = '<i></i><em></em><span>—</span>';
      key.querySelector('i').style.background = s.colour;
      key.querySelector('em').textContent = s.name;
      key.querySelector('em').style.fontStyle = 'normal';
      title.appendChild(key);
      return key.querySelector('span');
    });
    const canvas = document.createElement('canvas');
    root.append(title, canvas);
    parent.appendChild(root);
    this.root = root;
    this.surface = new Surface(canvas);
    // The y range eases towards the data so the scale does not flicker.
    this.lo = -1;
    this.hi = 1;
  }

  push(t, values) {
    this.data.push(t, values);
  }

  clear() {
    this.data.clear();
  }

  /** Update the numeric legend (cheap DOM writes, called at a few Hz). */
  legend() {
    const d = this.opts.digits ?? 2;
    this.data.series.forEach((s, i) => {
      this.values[i].textContent = fmt(s.last(), d);
    });
  }

  draw(windowS) {
    const ctx = this.surface.fit();
    const { w, h } = this.surface;
    this.surface.clear();
    const n = this.data.length;
    const padL = 40, padR = 6, padT = 6, padB = 16;
    const pw = w - padL - padR, ph = h - padT - padB;
    const tEnd = n ? this.data.t.last() : 0;
    const tStart = tEnd - windowS;

    // First visible sample: binary search in the (monotonic) time ring.
    let first = 0;
    { let lo = 0, hi = n; const t = this.data.t;
      while (lo < hi) { const mid = (lo + hi) >> 1; if (t.at(mid) < tStart) lo = mid + 1; else hi = mid; }
      first = Math.max(0, lo - 1); }

    let mn = Infinity, mx = -Infinity;
    for (const s of this.data.series) {
      for (let i = first; i < n; i++) {
        const v = s.at(i);
        if (v < mn) mn = v;
        if (v > mx) mx = v;
      }
    }
    if (!Number.isFinite(mn)) { mn = -1; mx = 1; }
    const minSpan = this.opts.minSpan ?? 0.1;
    if (mx - mn < minSpan) { const c = (mx + mn) / 2; mn = c - minSpan / 2; mx = c + minSpan / 2; }
    const margin = (mx - mn) * 0.08;
    mn -= margin; mx += margin;
    // Grow at once, shrink slowly.
    this.lo = mn < this.lo ? mn : this.lo + (mn - this.lo) * 0.05;
    this.hi = mx > this.hi ? mx : this.hi + (mx - this.hi) * 0.05;
    const lo = this.lo, hi = this.hi;
    const y = (v) => padT + ph - ((v - lo) / (hi - lo)) * ph;
    const x = (t) => padL + ((t - tStart) / windowS) * pw;

    // grid and labels
    ctx.font = '10px ui-monospace, monospace';
    ctx.fillStyle = '#6f7a88';
    ctx.strokeStyle = '#1f252d';
    ctx.lineWidth = 1;
    const step = niceStep(hi - lo, 4);
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
      const yy = Math.round(y(v)) + 0.5;
      ctx.beginPath(); ctx.moveTo(padL, yy); ctx.lineTo(w - padR, yy); ctx.stroke();
      ctx.fillText(Math.abs(v) < step / 1e6 ? '0' : +v.toPrecision(3) + '', padL - 4, yy);
    }
    if (lo < 0 && hi > 0) {
      ctx.strokeStyle = '#3a4450';
      const yy = Math.round(y(0)) + 0.5;
      ctx.beginPath(); ctx.moveTo(padL, yy); ctx.lineTo(w - padR, yy); ctx.stroke();
    }
    ctx.textAlign = 'center';
    ctx.textBaseline = 'alphabetic';
    const tStep = windowS <= 10 ? 2 : 5;
    ctx.strokeStyle = '#1a1f26';
    for (let k = 0; k <= windowS; k += tStep) {
      const xx = Math.round(x(tEnd - k)) + 0.5;
      ctx.beginPath(); ctx.moveTo(xx, padT); ctx.lineTo(xx, padT + ph); ctx.stroke();
      ctx.fillText(k === 0 ? 'now' : `−${k}s`, xx, h - 3);
    }

    // series
    ctx.save();
    ctx.beginPath(); ctx.rect(padL, padT, pw, ph); ctx.clip();
    ctx.lineWidth = 1.5;
    ctx.lineJoin = 'round';
    // At most one vertical stroke per pixel column: the column's first,
    // lowest, highest and last values, so spikes survive and a 30 s window
    // costs no more to draw than a 10 s one.
    const t = this.data.t;
    this.data.series.forEach((s, k) => {
      ctx.strokeStyle = this.opts.series[k].colour;
      ctx.beginPath();
      let pen = false;
      let col = NaN, lo = 0, hi = 0, last = 0;
      const flush = () => {
        if (!pen || Number.isNaN(col)) return;
        ctx.lineTo(col, y(lo));
        ctx.lineTo(col, y(hi));
        ctx.lineTo(col, y(last));
      };
      for (let i = first; i < n; i++) {
        const v = s.at(i);
        if (!Number.isFinite(v)) { flush(); pen = false; col = NaN; continue; }
        const xx = Math.round(x(t.at(i)));
        if (xx !== col) {
          flush();
          if (pen) ctx.lineTo(xx, y(v)); else { ctx.moveTo(xx, y(v)); pen = true; }
          col = xx; lo = hi = last = v;
        } else {
          if (v < lo) lo = v;
          if (v > hi) hi = v;
          last = v;
        }
      }
      flush();
      ctx.stroke();
    });
    ctx.restore();
  }
}
