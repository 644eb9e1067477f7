// The handle in the mapping's own axes: steering axis across, speed axis up
// (forward), the home dead band as the box where both axes read zero, and the
// felt force projected on the same two directions as an arrow.

import { Surface, fmt } from './canvas.js';

const JOINT_SPAN = 0.6;  // rad each way shown by default
const RADIAL_SPAN = 0.1; // m each way (cylindrical speed axis)
const FORCE_FULL = 4;    // N drawn as the panel's half size

function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/**
 * Offsets of the handle on the mapped axes and the two unit directions in
 * the Phantom frame that move along them (spec §3; eqs 5–7), under the
 * mapping signs of the telemetry (`home.signs`: φ = steer·α·Δθ1,
 * v = speed·β·Δθ3 or speed·β_r·Δr). Across: steering right (φ < 0), i.e.
 * −steer·Δθ1. Up: forward (v > 0), i.e. speed·Δθ3, or speed·Δr for the
 * cylindrical mapping. null until a frame with the signs has arrived.
 */
export function mappedAxes(f) {
  const q = f.q, qh = f.home && f.home.q_home, signs = f.home && f.home.signs;
  if (!Array.isArray(q) || !Array.isArray(qh) || !signs) return null;
  const { steer, speed } = signs;
  if (Math.abs(steer) !== 1 || Math.abs(speed) !== 1) return null;
  const [s1, c1] = [Math.sin(q[0]), Math.cos(q[0])];
  // ∂x/∂θ1 is along (−c1, −s1, 0) (eq 24); right is −steer times that.
  const right = [steer * c1, steer * s1, 0];
  const across = -steer * (q[0] - qh[0]);
  const cyl = f.mode && f.mode.mapping === 'cylindrical';
  const sign = (k) => (k > 0 ? '+' : '−');
  let fwd, up, label;
  if (cyl && Array.isArray(f.x) && Array.isArray(f.home.x0)) {
    const r = Math.hypot(f.x[0], f.x[1]);
    const r0 = Math.hypot(f.home.x0[0], f.home.x0[1]);
    up = speed * (r - r0);
    // +r is along (−s1, c1, 0).
    fwd = [-speed * s1, speed * c1, 0];
    label = `cylindrical: ${sign(-steer)}Δθ across, ${sign(speed)}Δr up`;
  } else {
    const [s3, c3] = [Math.sin(q[2]), Math.cos(q[2])];
    up = speed * (q[2] - qh[2]);
    // ∂x/∂θ3 is along (−s1·c3, c1·c3, s3) (eq 24).
    fwd = [-speed * s1 * c3, speed * c1 * c3, speed * s3];
    label = `joint: ${sign(-steer)}Δθ1 across, ${sign(speed)}Δθ3 up`;
  }
  return { across, up, right, fwd, cyl, label };
}

export class HandleView {
  constructor(canvas) {
    this.surface = new Surface(canvas);
    this.frame = null;
    this.target = null; // [across, up] of the simulated hand, when driven from here
  }

  push(f) { this.frame = f; }

  draw() {
    const ctx = this.surface.fit();
    const { w, h } = this.surface;
    this.surface.clear();
    const f = this.frame;
    const cx = w / 2, cy = h / 2;
    const half = Math.min(w, h) / 2 - 14;
    ctx.strokeStyle = '#1f252d';
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(cx + 0.5, 8); ctx.lineTo(cx + 0.5, h - 8);
    ctx.moveTo(8, cy + 0.5); ctx.lineTo(w - 8, cy + 0.5);
    ctx.stroke();
    ctx.fillStyle = '#6f7a88';
    ctx.font = '10px ui-monospace, monospace';
    ctx.textAlign = 'center';
    ctx.fillText('forward', cx, 12);
    ctx.fillText('reverse', cx, h - 3);
    ctx.textAlign = 'left';
    ctx.fillText('left', 4, cy - 4);
    ctx.textAlign = 'right';
    ctx.fillText('right', w - 4, cy - 4);
    if (!f) return;
    const ax = mappedAxes(f);
    if (!ax) return;
    const spanX = Math.max(JOINT_SPAN, Math.abs(ax.across) * 1.2);
    const spanY = Math.max(ax.cyl ? RADIAL_SPAN : JOINT_SPAN, Math.abs(ax.up) * 1.2);
    const X = (v) => cx + (v / spanX) * half;
    const Y = (v) => cy - (v / spanY) * half;

    // dead band: both axes inside ±band reads as home
    const band = (f.home && f.home.dead_band) || 0;
    const atHome = f.home && f.home.at_home;
    ctx.fillStyle = atHome ? 'rgba(53,196,106,.16)' : 'rgba(141,151,165,.10)';
    ctx.strokeStyle = atHome ? '#35c46a' : '#5a6573';
    ctx.setLineDash([3, 3]);
    ctx.beginPath();
    ctx.rect(X(-band), Y(band), X(band) - X(-band), Y(-band) - Y(band));
    ctx.fill(); ctx.stroke();
    ctx.setLineDash([]);

    if (this.target) {
      ctx.strokeStyle = '#9fd3ff';
      ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.arc(X(this.target[0]), Y(this.target[1]), 9, 0, 7); ctx.stroke();
    }

    // handle
    const hx = X(ax.across), hy = Y(ax.up);
    ctx.fillStyle = f.grip ? '#7cc4ff' : '#8d97a5';
    ctx.beginPath(); ctx.arc(hx, hy, 7, 0, 7); ctx.fill();

    // felt force
    const F = f.force && f.force.total;
    if (Array.isArray(F)) {
      const fx = dot(F, ax.right), fy = dot(F, ax.fwd);
      const k = half / FORCE_FULL;
      const ex = hx + fx * k, ey = hy - fy * k;
      const len = Math.hypot(ex - hx, ey - hy);
      if (len > 2) {
        const colour = f.force.clamped ? '#ef4444' : '#f0b429';
        ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = 3;
        ctx.beginPath(); ctx.moveTo(hx, hy); ctx.lineTo(ex, ey); ctx.stroke();
        const a = Math.atan2(ey - hy, ex - hx);
        ctx.beginPath();
        ctx.moveTo(ex + Math.cos(a) * 4, ey + Math.sin(a) * 4);
        ctx.lineTo(ex - Math.cos(a - 0.45) * 11, ey - Math.sin(a - 0.45) * 11);
        ctx.lineTo(ex - Math.cos(a + 0.45) * 11, ey - Math.sin(a + 0.45) * 11);
        ctx.closePath(); ctx.fill();
      }
    }
    ctx.fillStyle = '#6f7a88';
    ctx.textAlign = 'left';
    ctx.fillText(`±${fmt(spanX, 2)} rad × ±${fmt(spanY, ax.cyl ? 3 : 2)} ${ax.cyl ? 'm' : 'rad'} · arrow ${FORCE_FULL} N = edge`, 6, h - 16);
  }
}

