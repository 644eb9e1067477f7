//! What the loop publishes every tick, and how without allocating.

use std::sync::Arc;

use arc_swap::ArcSwap;
use control_core::{Controller, Gains, Inputs, Mode, Outputs};

use crate::core::devices::PortStatus;

use super::*;

/// What the loop publishes every tick.
#[derive(Clone, Copy, Debug)]
pub struct Snapshot {
    /// Seconds since the gateway started.
    pub t: f64,
    /// Tick counter.
    pub tick: u64,
    /// What the tick read.
    pub inputs: Inputs,
    /// What it decided.
    pub out: Outputs,
    /// Gains in force.
    pub gains: Gains,
    /// Mode in force.
    pub mode: Mode,
    /// Arm link.
    pub arm: PortStatus,
    /// Vehicle link.
    pub vehicle: PortStatus,
    /// Wheel speed reported by the car, m/s.
    pub wheel_speed: Option<f64>,
    /// Loop figures.
    pub stats: LoopStats,
    /// [`LoopFlags::estop_requests`] as this tick read it, before taking the flag.
    pub estop_requests_seen: u64,
}

impl Snapshot {
    /// The snapshot before the first tick: links down, nothing commanded.
    pub fn initial(ctl: &Controller) -> Self {
        let inputs = Inputs {
            arm_link_up: false,
            vehicle_link_up: false,
            ..Inputs::default()
        };
        let mut probe = ctl.clone();
        let out = probe.step(&inputs, 0.0);
        Self {
            t: 0.0,
            tick: 0,
            inputs,
            out,
            gains: *ctl.gains(),
            mode: *ctl.mode(),
            arm: PortStatus {
                age_s: f64::INFINITY,
                ..PortStatus::default()
            },
            vehicle: PortStatus {
                age_s: f64::INFINITY,
                ..PortStatus::default()
            },
            wheel_speed: None,
            stats: LoopStats::default(),
            estop_requests_seen: 0,
        }
    }
}

/// Publishes snapshots into an `ArcSwap` without allocating: it recycles a
/// few buffers and writes only into one no reader holds.
pub struct Publisher {
    shared: Arc<ArcSwap<Snapshot>>,
    spare: Vec<Arc<Snapshot>>,
}

impl Publisher {
    /// Buffers kept besides the published one.
    const SPARES: usize = 4;

    /// A publisher for `shared`, allocating its buffers now.
    pub fn new(shared: Arc<ArcSwap<Snapshot>>) -> Self {
        let first = **shared.load();
        let spare = (0..Self::SPARES).map(|_| Arc::new(first)).collect();
        Self { shared, spare }
    }

    /// Publish `snap`; false when every buffer was still being read (skipped).
    pub fn publish(&mut self, snap: &Snapshot) -> bool {
        let Some(i) = self
            .spare
            .iter_mut()
            .position(|a| Arc::get_mut(a).is_some())
        else {
            return false;
        };
        let mut buf = self.spare.swap_remove(i);
        if let Some(slot) = Arc::get_mut(&mut buf) {
            *slot = *snap;
        }
        let old = self.shared.swap(buf);
        // Length stays at SPARES, within the capacity allocated in `new`.
        self.spare.push(old);
        true
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn publisher_never_overwrites_a_buffer_being_read() {
        let ctl = Controller::new(control_core::Config::default());
        let shared = Arc::new(ArcSwap::from_pointee(Snapshot::initial(&ctl)));
        let mut p = Publisher::new(shared.clone());
        let mut held = Vec::new();
        let mut snap = **shared.load();
        for tick in 1..=20 {
            snap.tick = tick;
            if p.publish(&snap) {
                held.push(shared.load_full());
            }
        }
        // Every buffer we hold keeps the tick it was published with.
        let ticks: Vec<u64> = held.iter().map(|s| s.tick).collect();
        let mut sorted = ticks.clone();
        sorted.dedup();
        assert_eq!(ticks, sorted);
        assert!(ticks.len() <= Publisher::SPARES + 1);
        drop(held);
        snap.tick = 99;
        assert!(p.publish(&snap));
        assert_eq!(shared.load().tick, 99);
    }
}
