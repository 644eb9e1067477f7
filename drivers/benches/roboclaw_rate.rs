//! Torque (duty) update rate per joint with the arm's motors on two Roboclaws, measured against the emulators.
//!
//! Run: `cargo bench -p drivers --bench roboclaw_rate` (about 3 s per baud rate).
//! The emulators pace each reply at the wire time of the request and the reply
//! at the given baud (10 bits a byte), so the figure is the UART's budget as the
//! real `RoboclawMotors` scheduler uses it, plus this machine's thread wake-up latency.

use drivers::roboclaw::motors::{MotorsConfig, RoboclawMotors};
use sim::emu::roboclaw::{RoboclawBusConfig, RoboclawConfig, RoboclawEmu};
use std::time::{Duration, Instant};

fn main() {
    // `cargo bench` passes `--bench`; nothing else is taken from the command line.
    for baud in [115_200, 460_800] {
        let emu = RoboclawEmu::spawn_bus(RoboclawBusConfig {
            devices: vec![
                RoboclawConfig::default(),
                RoboclawConfig {
                    address: 0x81,
                    ..RoboclawConfig::default()
                },
            ],
            baud,
            link_path: None,
        })
        .expect("emulators");
        let mut cfg = MotorsConfig::new(emu.path());
        cfg.baud = baud;
        let m = RoboclawMotors::spawn(cfg).expect("motors");
        // The 1 kHz loop: new duties every millisecond for 3 s.
        let start = Instant::now();
        let mut next = start;
        while start.elapsed() < Duration::from_secs(3) {
            m.send([0.3, -0.3, 0.2], true);
            next += Duration::from_millis(1);
            if let Some(d) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        let h = m.health();
        println!(
            "roboclaw {baud} baud: updates/s per joint {:.0} {:.0} {:.0} (line budget: {:.0} per joint); \
             packets {} timeouts {} crc {}",
            h.updates_per_s[0],
            h.updates_per_s[1],
            h.updates_per_s[2],
            1.0 / (drivers::roboclaw::motors::wire_time(9, baud)
                + drivers::roboclaw::motors::wire_time(7, baud))
            .as_secs_f64(),
            h.packets,
            h.timeouts,
            h.crc_errors
        );
    }
}
