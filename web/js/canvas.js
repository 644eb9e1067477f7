// Canvas helpers shared by the charts, the map and the handle view.

/** Canvas background, as in style.css. */
export const BACKGROUND = '#0c0f13';

/**
 * Keeps a canvas's backing store matched to its CSS size and the device
 * pixel ratio; `fit()` returns the drawing context scaled to CSS pixels.
 */
export class Surface {
  constructor(canvas) {
    this.canvas = canvas;
    // Opaque: cheaper to composite than a transparent canvas over the page.
    this.ctx = canvas.getContext('2d', { alpha: false });
    this.w = 0;
    this.h = 0;
    this.dirtySize = true;
    new ResizeObserver(() => { this.dirtySize = true; }).observe(canvas);
  }

  /** How many times any canvas was resized (a diagnostic: it should stay small). */
  static resizes = 0;

  /** Paint the whole canvas in its background colour (it is opaque). */
  clear() {
    const ctx = this.ctx;
    ctx.fillStyle = BACKGROUND;
    ctx.fillRect(0, 0, this.w, this.h);
  }

  fit() {
    if (this.dirtySize) {
      this.dirtySize = false;
      Surface.resizes += 1;
      const dpr = window.devicePixelRatio || 1;
      const w = Math.max(1, this.canvas.clientWidth);
      const h = Math.max(1, this.canvas.clientHeight);
      this.w = w;
      this.h = h;
      this.canvas.width = Math.round(w * dpr);
      this.canvas.height = Math.round(h * dpr);
      this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    }
    return this.ctx;
  }
}

/** A "nice" tick step (1, 2 or 5 × 10^k) for a span split into about `n` parts. */
export function niceStep(span, n) {
  const raw = span / Math.max(1, n);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const f = raw / mag;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * mag;
}

/** Format a number with a sensible number of digits for a readout. */
export function fmt(v, digits = 2) {
  if (v === null || v === undefined || !Number.isFinite(v)) return '—';
  return v.toFixed(digits);
}

/** Colours for ranges relative to a threshold: near, mid, far. */
export function rangeColour(d, threshold) {
  if (!Number.isFinite(d)) return '#5a6573';
  if (d < threshold) return '#ef4444';
  if (d < 2 * threshold) return '#f0b429';
  return '#35c46a';
}
