//! The arm's motors on two Roboclaws multi-dropped on one pty: the real `RoboclawMotors` against the emulators.
#![allow(clippy::unwrap_used)]

mod common;

use common::{temp_dir, wait_until};
use control_core::{ArmMotorFault, MotorFault};
use drivers::roboclaw::motors::{Channel, JointMotor, MotorsConfig, RoboclawMotors};
use drivers::roboclaw::{STATUS_M1_OVERCURRENT, STATUS_TEMP_ERROR};
use sim::emu::roboclaw::{RoboclawBusConfig, RoboclawConfig, RoboclawEmu};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

const HANG: Duration = Duration::from_secs(10);

fn bus(link: Option<PathBuf>) -> RoboclawEmu {
    RoboclawEmu::spawn_bus(RoboclawBusConfig {
        devices: vec![
            RoboclawConfig::default(),
            RoboclawConfig {
                address: 0x81,
                ..RoboclawConfig::default()
            },
        ],
        baud: 115_200,
        link_path: link,
    })
    .unwrap()
}

/// Joint 3 turned the other way (sign −1), the default mapping otherwise.
fn config(path: PathBuf) -> MotorsConfig {
    let mut c = MotorsConfig::new(path);
    c.joints[2] = JointMotor {
        address: 0x81,
        channel: Channel::M1,
        sign: -1,
    };
    c
}

/// A stand-in for the 1 kHz loop: keeps sending `duty` until dropped.
struct Loop {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Loop {
    fn start(m: &Arc<RoboclawMotors>, duty: [f64; 3], enable: bool) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (s, m) = (stop.clone(), m.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::SeqCst) {
                m.send(duty, enable);
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Loop {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn duties_reach_both_roboclaws_on_one_line_and_a_silent_loop_lets_their_timeout_stop_them() {
    let emu = bus(None);
    let m = Arc::new(RoboclawMotors::spawn(config(emu.path())).unwrap());
    let lp = Loop::start(&m, [0.5, -0.25, 0.5], true);
    assert!(wait_until(HANG, || {
        emu.stats_of(0x80).unwrap().applied == [16384, -8192]
            && emu.stats_of(0x81).unwrap().applied == [-16384, 0]
    }));
    let h = m.health();
    assert!(h.up && h.fault.is_none(), "{h:?}");
    // The start-up checks set each Roboclaw's own serial timeout.
    assert_eq!(
        emu.stats_of(0x81).unwrap().serial_timeout,
        Duration::from_millis(200)
    );
    assert_eq!(emu.stats_of(0x80).unwrap().crc_errors, 0);
    // Each joint gets a measured update rate, bounded by what the UART carries
    // (a duty packet and its ack take at least 608 µs at 115200 baud), not by the loop.
    assert!(wait_until(HANG, || m
        .health()
        .updates_per_s
        .iter()
        .all(|&x| x > 0.0)));
    let r = m.health().updates_per_s;
    assert!(r.iter().all(|&x| x < 1.0 / 608e-6), "{r:?}");
    // The loop stops: nothing more is sent, and the Roboclaws stop the motors themselves.
    drop(lp);
    assert!(wait_until(HANG, || emu.stats_of(0x80).unwrap().timed_out
        && emu.stats_of(0x81).unwrap().timed_out));
    assert_eq!(emu.stats_of(0x80).unwrap().applied, [0, 0]);
    drop(m);
}

#[test]
fn status_errors_and_silence_are_named_faults_and_zero_every_duty() {
    let emu = bus(None);
    let m = Arc::new(RoboclawMotors::spawn(config(emu.path())).unwrap());
    let _lp = Loop::start(&m, [0.3, 0.3, 0.3], true);
    assert!(
        wait_until(HANG, || emu.stats_of(0x81).unwrap().applied[0] != 0),
        "{:?} {:?}",
        m.health(),
        emu.stats_of(0x81)
    );
    emu.set_status(0x81, STATUS_M1_OVERCURRENT | STATUS_TEMP_ERROR);
    let over = ArmMotorFault {
        address: 0x81,
        fault: MotorFault::OverCurrentM1,
    };
    assert!(
        wait_until(HANG, || m.health().fault == Some(over)),
        "{:?}",
        m.health()
    );
    assert!(wait_until(HANG, || {
        emu.stats_of(0x80).unwrap().applied == [0, 0]
            && emu.stats_of(0x81).unwrap().applied == [0, 0]
    }));
    emu.set_status(0x81, 0);
    assert!(wait_until(HANG, || m.health().fault.is_none()));
    assert!(wait_until(HANG, || emu.stats_of(0x80).unwrap().applied != [0, 0]));
    // The E-stop input of 0x80 (latching).
    emu.estop_at(0x80);
    let estop = ArmMotorFault {
        address: 0x80,
        fault: MotorFault::EStop,
    };
    assert!(wait_until(HANG, || m.health().fault == Some(estop)));
    emu.power_cycle_at(0x80);
    assert!(wait_until(HANG, || m.health().fault.is_none()));
    // 0x81 stops answering: after a few timeouts it is "not answering".
    let before = m.health().timeouts;
    emu.set_mute(0x81, true);
    let silent = ArmMotorFault {
        address: 0x81,
        fault: MotorFault::NotAnswering,
    };
    assert!(wait_until(HANG, || m.health().fault == Some(silent)));
    assert!(m.health().timeouts >= before + 3);
    assert!(wait_until(HANG, || emu.stats_of(0x80).unwrap().applied == [0, 0]));
    emu.set_mute(0x81, false);
    assert!(wait_until(HANG, || m.health().fault.is_none()));
}

#[test]
fn unplugging_the_roboclaw_port_is_a_fault_and_replugging_recovers_without_restart() {
    let dir = temp_dir("roboclaw-replug");
    let link = dir.join("roboclaw");
    let emu = bus(Some(link.clone()));
    let m = Arc::new(RoboclawMotors::spawn(config(link.clone())).unwrap());
    let _lp = Loop::start(&m, [0.2, 0.2, 0.2], true);
    assert!(wait_until(HANG, || m.health().up && m.health().fault.is_none()));
    emu.unplug();
    let down = ArmMotorFault {
        address: 0,
        fault: MotorFault::PortDown,
    };
    assert!(
        wait_until(HANG, || m.health().fault == Some(down)),
        "{:?}",
        m.health()
    );
    assert!(!m.health().up);
    emu.replug().unwrap();
    assert!(wait_until(HANG, || m.health().up && m.health().fault.is_none()));
    assert_eq!(m.health().reconnects, 1);
    let before = emu.stats_of(0x81).unwrap().duty_packets[0];
    assert!(wait_until(HANG, || emu
        .stats_of(0x81)
        .unwrap()
        .duty_packets[0]
        > before));
    let _ = std::fs::remove_dir_all(dir);
}
