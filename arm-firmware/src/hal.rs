//! The hardware the firmware logic needs, as small traits: one per peripheral.
//!
//! The Teensy build (`firmware/teensy4`) implements them on the i.MX RT's
//! ENC, FlexPWM, ADC, GPT and USB CDC; the simulator (`sim::emu::firmware`)
//! on a simulated arm and a pseudo-terminal. The logic in [`crate::Firmware`]
//! sees nothing else.

/// Quadrature encoder counters of the three motor shafts.
pub trait Encoders {
    /// Counts of each shaft after ×4 decoding; they never reset while powered.
    fn counts(&mut self) -> [i32; 3];
}

/// The three motor drivers (an H-bridge each: PWM, direction, a shared enable).
pub trait Motors {
    /// Drive the motors from `now_us` on: duties in −32767…32767 (sign = direction),
    /// `enable` false turns the drivers off (the duties are then all 0).
    ///
    /// Called once per tick, before the encoders are read. `now_us` is the
    /// firmware's clock; hardware ignores it, a simulated motor integrates
    /// its physics up to it.
    fn drive(&mut self, now_us: u64, duty: [i16; 3], enable: bool);
}

/// The grip force sensor (an FSR on an ADC pin).
pub trait Grip {
    /// The raw 10-bit reading (0…1023), or `None` when the presence check
    /// fails (the board's pull-down reads the sensor as unplugged).
    ///
    /// Readings above 1023 are out of range and reported as absent too.
    fn read(&mut self) -> Option<u16>;
}

/// A free-running microsecond clock.
pub trait Clock {
    /// Microseconds since boot; monotonic, never wraps in practice (`u64`).
    fn now_us(&mut self) -> u64;
}

/// The serial byte stream to the gateway (USB CDC on the Teensy).
pub trait Serial {
    /// Copy bytes that have arrived into `buf` without waiting; returns how
    /// many (0 when none, or when the line is down).
    fn read(&mut self, buf: &mut [u8]) -> usize;
    /// Write `bytes`, waiting at most `max_wait_us` for room; returns how many
    /// went out (fewer than `bytes.len()` when the host is not reading or the
    /// line is down).
    fn write(&mut self, bytes: &[u8], max_wait_us: u32) -> usize;
    /// Whether the host holds the line open (USB CDC: the DTR bit).
    fn dtr(&mut self) -> bool;
}

/// Everything the tick touches: encoders, motors and grip on one board.
///
/// One object rather than three so that a simulated arm, whose encoders
/// follow its motors, can implement all of them.
pub trait Board: Encoders + Motors + Grip {}

impl<T: Encoders + Motors + Grip> Board for T {}
