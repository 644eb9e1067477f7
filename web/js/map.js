// Top-down map in the world frame: scene obstacles (sim), the estimated pose
// and its trail, the true pose (sim) and the range-sensor rays.

import { Ring } from './ring.js';
import { Surface, niceStep, rangeColour } from './canvas.js';

const TRAIL = 1500; // points: 30 s at 50 Hz
const CAR_L = 0.42, CAR_W = 0.24; // drawn size of the car, m

export class MapView {
  constructor(canvas) {
    this.surface = new Surface(canvas);
    this.scene = null;
    this.span = 12; // metres across the canvas
    this.trailX = new Ring(TRAIL);
    this.trailY = new Ring(TRAIL);
    this.trueX = new Ring(TRAIL);
    this.trueY = new Ring(TRAIL);
    this.frame = null;
    canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.zoom(e.deltaY > 0 ? 1.2 : 1 / 1.2);
    }, { passive: false });
  }

  zoom(f) {
    this.span = Math.min(200, Math.max(1.5, this.span * f));
  }

  clearTrail() {
    this.trailX.clear(); this.trailY.clear();
    this.trueX.clear(); this.trueY.clear();
  }

  setScene(scene) {
    this.scene = scene;
  }

  push(f) {
    this.frame = f;
    if (Array.isArray(f.pose)) { this.trailX.push(f.pose[0]); this.trailY.push(f.pose[1]); }
    if (Array.isArray(f.true_pose)) { this.trueX.push(f.true_pose[0]); this.trueY.push(f.true_pose[1]); }
  }

  draw() {
    const ctx = this.surface.fit();
    const { w, h } = this.surface;
    this.surface.clear();
    const f = this.frame;
    const pose = f && Array.isArray(f.pose) ? f.pose : [0, 0, 0];
    const truth = f && Array.isArray(f.true_pose) ? f.true_pose : null;
    // Follow the car; world x to the right, y up.
    const s = Math.min(w, h) / this.span;
    const cx = pose[0], cy = pose[1];
    const X = (x) => w / 2 + (x - cx) * s;
    const Y = (y) => h / 2 - (y - cy) * s;

    // metre grid
    const step = niceStep(this.span, 8);
    ctx.strokeStyle = '#161b21';
    ctx.lineWidth = 1;
    ctx.beginPath();
    const x0 = Math.floor((cx - w / s / 2) / step) * step;
    for (let x = x0; x <= cx + w / s / 2; x += step) { const xx = Math.round(X(x)) + 0.5; ctx.moveTo(xx, 0); ctx.lineTo(xx, h); }
    const y0 = Math.floor((cy - h / s / 2) / step) * step;
    for (let y = y0; y <= cy + h / s / 2; y += step) { const yy = Math.round(Y(y)) + 0.5; ctx.moveTo(0, yy); ctx.lineTo(w, yy); }
    ctx.stroke();

    // scene
    if (this.scene) {
      ctx.strokeStyle = '#8d97a5';
      ctx.lineWidth = 3;
      ctx.lineCap = 'round';
      ctx.beginPath();
      for (const wl of this.scene.walls || []) {
        if (wl.length < 4) continue;
        ctx.moveTo(X(wl[0]), Y(wl[1])); ctx.lineTo(X(wl[2]), Y(wl[3]));
      }
      ctx.stroke();
      ctx.fillStyle = '#3a4350';
      ctx.strokeStyle = '#6b7684';
      ctx.lineWidth = 1.5;
      for (const b of this.scene.boxes || []) {
        if (b.length < 5) continue;
        const [bx, by, bw, bh, th] = b;
        ctx.save();
        ctx.translate(X(bx), Y(by));
        ctx.rotate(-th);
        ctx.beginPath();
        ctx.rect(-bw * s / 2, -bh * s / 2, bw * s, bh * s);
        ctx.fill(); ctx.stroke();
        ctx.restore();
      }
    }

    // trails
    const trail = (rx, ry, colour) => {
      if (rx.length < 2) return;
      ctx.strokeStyle = colour;
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(X(rx.at(0)), Y(ry.at(0)));
      for (let i = 1; i < rx.length; i++) ctx.lineTo(X(rx.at(i)), Y(ry.at(i)));
      ctx.stroke();
    };
    trail(this.trueX, this.trueY, 'rgba(199,146,234,.55)');
    trail(this.trailX, this.trailY, 'rgba(124,196,255,.7)');

    // rays: the sensors measure from where the car really is, so use the
    // true pose when the simulator gives one, else the estimate.
    if (f && Array.isArray(f.ranges) && Array.isArray(f.sensors)) {
      const at = truth || pose;
      ctx.lineWidth = 2;
      f.sensors.forEach((sen, i) => {
        const d = f.ranges[i];
        const max = sen.max_range || 4;
        const len = Number.isFinite(d) ? Math.min(d, max) : max;
        const a = at[2] + sen.bearing;
        const colour = rangeColour(d, sen.threshold);
        const ex = at[0] + Math.cos(a) * len, ey = at[1] + Math.sin(a) * len;
        const echo = d < max;
        ctx.strokeStyle = colour;
        ctx.globalAlpha = echo ? 0.9 : 0.3;
        ctx.lineWidth = echo ? 2 : 1;
        ctx.setLineDash(echo ? [] : [2, 4]);
        ctx.beginPath(); ctx.moveTo(X(at[0]), Y(at[1])); ctx.lineTo(X(ex), Y(ey)); ctx.stroke();
        ctx.setLineDash([]);
        if (d < max) { ctx.fillStyle = colour; ctx.beginPath(); ctx.arc(X(ex), Y(ey), 3, 0, 7); ctx.fill(); }
        ctx.globalAlpha = 1;
      });
    }

    // lidar returns (ROS 2 link): points around where the car really is.
    if (f && Array.isArray(f.scan)) {
      const at = truth || pose;
      ctx.fillStyle = 'rgba(255,203,107,.8)';
      for (const p of f.scan) {
        if (!Array.isArray(p) || p.length < 2 || !Number.isFinite(p[1])) continue;
        const a = at[2] + p[0];
        ctx.fillRect(X(at[0] + Math.cos(a) * p[1]) - 1, Y(at[1] + Math.sin(a) * p[1]) - 1, 2.5, 2.5);
      }
    }

    const car = (p, fill, stroke, dashed) => {
      ctx.save();
      ctx.translate(X(p[0]), Y(p[1]));
      ctx.rotate(-p[2]);
      const l = Math.max(CAR_L * s, 14), wd = Math.max(CAR_W * s, 8);
      ctx.beginPath();
      ctx.moveTo(l / 2, 0); ctx.lineTo(l / 4, -wd / 2); ctx.lineTo(-l / 2, -wd / 2);
      ctx.lineTo(-l / 2, wd / 2); ctx.lineTo(l / 4, wd / 2); ctx.closePath();
      if (dashed) ctx.setLineDash([4, 3]);
      if (fill) { ctx.fillStyle = fill; ctx.fill(); }
      ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke();
      ctx.restore();
    };
    if (truth) car(truth, null, '#c792ea', true);
    car(pose, 'rgba(124,196,255,.85)', '#e6f4ff', false);

    // scale bar
    ctx.fillStyle = '#8d97a5';
    ctx.strokeStyle = '#8d97a5';
    ctx.lineWidth = 2;
    ctx.font = '11px ui-monospace, monospace';
    const bar = step * s;
    ctx.beginPath(); ctx.moveTo(10, h - 12); ctx.lineTo(10 + bar, h - 12); ctx.stroke();
    ctx.fillText(`${+step.toPrecision(2)} m`, 14 + bar, h - 8);
  }
}
