//! Counters and histograms shared between the loop and `/metrics`, as atomics
//! (the loop only increments; nobody locks), and their Prometheus text.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

use crate::core::devices::PortStatus;
pub use crate::core::devices::{DROP_REASONS, DropReason, RxDropped};

/// Bucket upper bounds of the loop histograms, s.
pub const BUCKETS_S: [f64; 13] = [
    5e-6, 10e-6, 25e-6, 50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 100e-3,
];

/// A Prometheus histogram over [`BUCKETS_S`], lock-free.
#[derive(Debug, Default)]
pub struct AtomicHistogram {
    buckets: [AtomicU64; BUCKETS_S.len()],
    count: AtomicU64,
    sum_ns: AtomicU64,
}

impl AtomicHistogram {
    /// Record one observation, ns.
    pub fn record_ns(&self, ns: u64) {
        let s = ns as f64 * 1e-9;
        if let Some(i) = BUCKETS_S.iter().position(|&b| s <= b) {
            self.buckets[i].fetch_add(1, Relaxed);
        }
        self.count.fetch_add(1, Relaxed);
        self.sum_ns.fetch_add(ns, Relaxed);
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} histogram");
        let mut cumulative = 0;
        for (b, n) in BUCKETS_S.iter().zip(&self.buckets) {
            cumulative += n.load(Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {cumulative}");
        }
        let count = self.count.load(Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let _ = writeln!(
            out,
            "{name}_sum {}",
            self.sum_ns.load(Relaxed) as f64 * 1e-9
        );
        let _ = writeln!(out, "{name}_count {count}");
    }
}

/// Everything the gateway counts.
#[derive(Debug, Default)]
pub struct Metrics {
    /// How late each tick started past its deadline.
    pub lateness: AtomicHistogram,
    /// Time spent working in each tick.
    pub compute: AtomicHistogram,
    /// Ticks run.
    pub ticks: AtomicU64,
    /// Ticks whose work ran past the next deadline.
    pub overruns: AtomicU64,
    /// Deadlines skipped after a stall (never run late in a burst).
    pub missed: AtomicU64,
    /// Snapshots not published because every buffer was still being read.
    pub snapshots_skipped: AtomicU64,
    /// WebSocket clients connected now.
    pub ws_clients: AtomicU64,
    /// Telemetry frames sent to clients.
    pub ws_frames_sent: AtomicU64,
    /// Telemetry frames a slow client lost.
    pub ws_frames_dropped: AtomicU64,
    /// `hand` messages dropped over a client's rate (`http::ws::HAND_RATE_HZ`).
    pub ws_hand_dropped: AtomicU64,
    /// Telemetry frames built.
    pub telemetry_frames: AtomicU64,
    /// HTTP requests refused with 4xx.
    pub http_client_errors: AtomicU64,
    /// Connections closed to make room for a newcomer at a cap (the one longest without a request).
    pub http_connections_evicted: AtomicU64,
    /// Wrong operator tokens presented (REST and WebSocket).
    pub auth_failures: AtomicU64,
    /// Token checks answered 429 unread, the address being in its backoff.
    pub auth_throttled: AtomicU64,
    /// `server.estop_udp` datagrams that latched the e-stop.
    pub estop_udp_latched: AtomicU64,
    /// `server.estop_udp` datagrams ignored (not `ESTOP`).
    pub estop_udp_ignored: AtomicU64,
}

/// Link and state figures read from the newest snapshot for `/metrics`.
#[derive(Clone, Copy, Debug, Default)]
pub struct LinkFigures {
    /// The arm link.
    pub arm: PortStatus,
    /// The vehicle link.
    pub vehicle: PortStatus,
    /// E-stop latched.
    pub estop: bool,
    /// Supervisor state as a number (`Disarmed` 0 … `Fault` 4).
    pub state: u8,
}

impl Metrics {
    /// Prometheus text exposition.
    pub fn render(&self, links: &LinkFigures) -> String {
        let mut out = String::with_capacity(4096);
        self.lateness.render(
            &mut out,
            "teleop_loop_lateness_seconds",
            "How late each control tick started past its deadline.",
        );
        self.compute.render(
            &mut out,
            "teleop_loop_compute_seconds",
            "Work time of each control tick.",
        );
        let counters = [
            ("teleop_loop_ticks_total", "Control ticks run.", &self.ticks),
            (
                "teleop_loop_overruns_total",
                "Ticks whose work ran past the next deadline.",
                &self.overruns,
            ),
            (
                "teleop_loop_missed_ticks_total",
                "Deadlines skipped after a stall.",
                &self.missed,
            ),
            (
                "teleop_snapshots_skipped_total",
                "Telemetry snapshots not published because all buffers were in use.",
                &self.snapshots_skipped,
            ),
            (
                "teleop_ws_frames_sent_total",
                "Telemetry frames sent to WebSocket clients.",
                &self.ws_frames_sent,
            ),
            (
                "teleop_ws_frames_dropped_total",
                "Telemetry frames slow WebSocket clients lost.",
                &self.ws_frames_dropped,
            ),
            (
                "teleop_ws_hand_dropped_total",
                "Hand messages dropped over a WebSocket client's rate.",
                &self.ws_hand_dropped,
            ),
            (
                "teleop_telemetry_frames_total",
                "Telemetry frames built.",
                &self.telemetry_frames,
            ),
            (
                "teleop_http_client_errors_total",
                "HTTP requests answered with a 4xx.",
                &self.http_client_errors,
            ),
            (
                "teleop_http_connections_evicted_total",
                "Connections closed at a cap to make room, the one longest without a request first.",
                &self.http_connections_evicted,
            ),
            (
                "teleop_auth_failures_total",
                "Wrong operator tokens presented, REST and WebSocket.",
                &self.auth_failures,
            ),
            (
                "teleop_auth_throttled_total",
                "Token checks refused with 429 while the address waits out its backoff.",
                &self.auth_throttled,
            ),
            (
                "teleop_estop_udp_latched_total",
                "E-stop datagrams (server.estop_udp) that latched the e-stop.",
                &self.estop_udp_latched,
            ),
            (
                "teleop_estop_udp_ignored_total",
                "Datagrams on server.estop_udp that were not an e-stop.",
                &self.estop_udp_ignored,
            ),
        ];
        for (name, help, v) in counters {
            counter(&mut out, name, help, v.load(Relaxed));
        }
        gauge(
            &mut out,
            "teleop_ws_clients",
            "WebSocket clients connected.",
            self.ws_clients.load(Relaxed) as f64,
        );
        links.render(&mut out);
        gauge(
            &mut out,
            "teleop_estop",
            "Whether the e-stop is latched.",
            f64::from(u8::from(links.estop)),
        );
        gauge(
            &mut out,
            "teleop_state",
            "Supervisor state: 0 Disarmed, 1 Driving, 2 Homing, 3 EStopped, 4 Fault.",
            f64::from(links.state),
        );
        out
    }
}

impl LinkFigures {
    fn links(&self) -> [(&'static str, &PortStatus); 2] {
        [("arm", &self.arm), ("vehicle", &self.vehicle)]
    }

    fn render(&self, out: &mut String) {
        let links = self.links();
        for (name, help, link) in [
            (
                "teleop_arm_frames_total",
                "Valid frames from the arm.",
                "arm",
            ),
            (
                "teleop_vehicle_frames_total",
                "Valid telemetry packets from the car.",
                "vehicle",
            ),
        ] {
            let frames = links.iter().find(|l| l.0 == link).map_or(0, |l| l.1.frames);
            counter(out, name, help, frames);
        }
        let name = "teleop_link_rx_dropped_total";
        let _ = writeln!(
            out,
            "# HELP {name} Frames or datagrams received and dropped, by link and reason."
        );
        let _ = writeln!(out, "# TYPE {name} counter");
        for (link, h) in links {
            for &reason in DropReason::ALL {
                let n = h.rx_dropped.get(reason);
                let reason = reason.name();
                let _ = writeln!(out, "{name}{{link=\"{link}\",reason=\"{reason}\"}} {n}");
            }
        }
        let name = "teleop_link_send_errors_total";
        let _ = writeln!(
            out,
            "# HELP {name} Frames or datagrams the driver failed to send, by link."
        );
        let _ = writeln!(out, "# TYPE {name} counter");
        for (link, h) in links {
            let _ = writeln!(out, "{name}{{link=\"{link}\"}} {}", h.send_errors);
        }
        let _ = writeln!(
            out,
            "# HELP teleop_link_rtt_seconds The network's round trip, where the link measures one."
        );
        let _ = writeln!(out, "# TYPE teleop_link_rtt_seconds gauge");
        for (link, h) in links {
            if let Some(r) = h.rtt_s.filter(|r| r.is_finite()) {
                let _ = writeln!(out, "teleop_link_rtt_seconds{{link=\"{link}\"}} {r}");
            }
        }
        // Only when Roboclaws drive the arm's motors (`[arm] motors = "roboclaw"`).
        if let Some(m) = self.arm.motors {
            for (name, help, v) in [
                (
                    "teleop_roboclaw_packets_total",
                    "Exchanges with the arm's Roboclaws completed (request and reply).",
                    m.packets,
                ),
                (
                    "teleop_roboclaw_timeouts_total",
                    "Requests to the arm's Roboclaws that got no reply in time.",
                    m.timeouts,
                ),
                (
                    "teleop_roboclaw_crc_errors_total",
                    "Replies from the arm's Roboclaws with a bad CRC or length.",
                    m.crc_errors,
                ),
                (
                    "teleop_roboclaw_bad_acks_total",
                    "Writes to the arm's Roboclaws answered by another byte than the ack.",
                    m.bad_acks,
                ),
                (
                    "teleop_roboclaw_reconnects_total",
                    "Times the Roboclaws' serial port was reopened.",
                    m.reconnects,
                ),
            ] {
                counter(out, name, help, v);
            }
            let name = "teleop_roboclaw_updates_per_second";
            let _ = writeln!(
                out,
                "# HELP {name} Duty updates each joint's motor got per second (the UART's budget shared)."
            );
            let _ = writeln!(out, "# TYPE {name} gauge");
            for (j, r) in m.updates_per_s.iter().enumerate() {
                let _ = writeln!(out, "{name}{{joint=\"{j}\"}} {r}");
            }
        }
        let _ = writeln!(out, "# HELP teleop_link_up Whether each link is up.");
        let _ = writeln!(out, "# TYPE teleop_link_up gauge");
        for (link, h) in links {
            let _ = writeln!(out, "teleop_link_up{{link=\"{link}\"}} {}", u8::from(h.up));
        }
    }
}

fn counter(out: &mut String, name: &str, help: &str, v: u64) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} counter");
    let _ = writeln!(out, "{name} {v}");
}

fn gauge(out: &mut String, name: &str, help: &str, v: f64) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} gauge");
    let _ = writeln!(out, "{name} {v}");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roboclaw_counters_appear_only_when_roboclaws_drive_the_arm() {
        let mut figures = LinkFigures::default();
        let text = Metrics::default().render(&figures);
        assert!(!text.contains("teleop_roboclaw_"));
        figures.arm.motors = Some(crate::core::devices::MotorFigures {
            packets: 7,
            timeouts: 2,
            crc_errors: 1,
            bad_acks: 3,
            reconnects: 0,
            updates_per_s: [700.0, 700.0, 699.0],
        });
        let text = Metrics::default().render(&figures);
        assert!(text.contains("teleop_roboclaw_packets_total 7\n"));
        assert!(text.contains("teleop_roboclaw_timeouts_total 2\n"));
        assert!(text.contains("teleop_roboclaw_crc_errors_total 1\n"));
        assert!(text.contains("teleop_roboclaw_bad_acks_total 3\n"));
        assert!(text.contains("teleop_roboclaw_updates_per_second{joint=\"2\"} 699\n"));
    }

    #[test]
    fn every_link_and_reason_has_its_own_series() {
        let mut figures = LinkFigures::default();
        figures.arm.rx_dropped.set(DropReason::Crc, 7);
        figures.arm.rx_dropped.set(DropReason::Stale, 2);
        figures.arm.rx_dropped.set(DropReason::Clock, 4);
        figures.vehicle.rx_dropped.set(DropReason::Foreign, 3);
        figures.vehicle.send_errors = 5;
        figures.vehicle.up = true;
        assert_eq!(figures.arm.rx_dropped.total(), 13);
        let out = Metrics::default().render(&figures);
        for line in [
            "teleop_link_rx_dropped_total{link=\"arm\",reason=\"crc\"} 7",
            "teleop_link_rx_dropped_total{link=\"arm\",reason=\"stale\"} 2",
            "teleop_link_rx_dropped_total{link=\"arm\",reason=\"framing\"} 0",
            "teleop_link_rx_dropped_total{link=\"arm\",reason=\"clock\"} 4",
            "teleop_link_rx_dropped_total{link=\"vehicle\",reason=\"clock\"} 0",
            "teleop_link_rx_dropped_total{link=\"vehicle\",reason=\"foreign\"} 3",
            "teleop_link_send_errors_total{link=\"vehicle\"} 5",
            "teleop_link_send_errors_total{link=\"arm\"} 0",
            "teleop_link_up{link=\"vehicle\"} 1",
        ] {
            assert!(out.lines().any(|l| l == line), "no {line:?} in\n{out}");
        }
        // One HELP and TYPE per family, not per series.
        assert_eq!(
            out.matches("# TYPE teleop_link_rx_dropped_total").count(),
            1
        );
        assert!(!out.contains("crc_errors"), "{out}");
    }

    #[test]
    fn histogram_is_cumulative_and_counts_everything() {
        let h = AtomicHistogram::default();
        h.record_ns(3_000); // 3 µs
        h.record_ns(30_000); // 30 µs
        h.record_ns(1_000_000_000); // 1 s: only in +Inf
        let mut out = String::new();
        h.render(&mut out, "x", "help");
        assert!(out.contains("x_bucket{le=\"0.000005\"} 1"), "{out}");
        assert!(out.contains("x_bucket{le=\"0.00005\"} 2"), "{out}");
        assert!(out.contains("x_bucket{le=\"+Inf\"} 3"), "{out}");
        assert!(out.contains("x_count 3"), "{out}");
    }
}
