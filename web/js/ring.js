// Fixed-capacity ring buffers: memory is allocated once, so an hour of 50 Hz
// telemetry uses exactly as much as the first minute.

/** A ring of `capacity` float samples; the oldest is overwritten when full. */
export class Ring {
  constructor(capacity) {
    this.data = new Float64Array(capacity);
    this.capacity = capacity;
    this.start = 0;
    this.length = 0;
  }

  push(value) {
    const end = (this.start + this.length) % this.capacity;
    this.data[end] = value;
    if (this.length < this.capacity) this.length += 1;
    else this.start = (this.start + 1) % this.capacity;
  }

  /** The i-th oldest sample (0 = oldest). */
  at(i) {
    return this.data[(this.start + i) % this.capacity];
  }

  last() {
    return this.length ? this.at(this.length - 1) : NaN;
  }

  clear() {
    this.start = 0;
    this.length = 0;
  }
}

/**
 * Time-aligned series sharing one time ring: `push(t, [v0, v1, ...])`.
 * Every ring has the same capacity, so index i is the same instant in each.
 */
export class SeriesSet {
  constructor(capacity, count) {
    this.t = new Ring(capacity);
    this.series = Array.from({ length: count }, () => new Ring(capacity));
  }

  push(t, values) {
    this.t.push(t);
    for (let i = 0; i < this.series.length; i++) {
      const v = values[i];
      this.series[i].push(Number.isFinite(v) ? v : NaN);
    }
  }

  clear() {
    this.t.clear();
    for (const s of this.series) s.clear();
  }

  get length() {
    return this.t.length;
  }
}
