//! A thin blocking client: one request, one reply, with a deadline.
//!
//! ```text
//!  transact(addr, req):  drop stale input ─► write request ─► read reply_len bytes
//!                        before the deadline ─► parse (CRC) ─► retry on failure
//! ```
//!
//! Blocking is fine here because the client belongs on its own thread (the
//! Roboclaw answers in well under a millisecond at 115200 baud; the timeout is
//! for the packet it silently drops). Keep the control loop off this thread.

use super::{Reply, Request, RoboclawError, duty, encode_request, parse_reply};
use serialport::{ClearBuffer, SerialPort};
use std::io::ErrorKind;
use std::time::{Duration, Instant};

/// Blocking Roboclaw client on any serial port.
pub struct RoboclawClient<P: SerialPort> {
    port: P,
    address: u8,
    timeout: Duration,
    retries: u32,
    buf: Vec<u8>,
}

impl<P: SerialPort> RoboclawClient<P> {
    /// A client for the device at `address` on `port`; 20 ms reply timeout, one retry.
    pub fn new(port: P, address: u8) -> Result<Self, RoboclawError> {
        super::check_addr(address)?;
        Ok(Self {
            port,
            address,
            timeout: Duration::from_millis(20),
            retries: 1,
            buf: Vec::with_capacity(16),
        })
    }

    /// Change the reply timeout.
    pub fn with_timeout(mut self, timeout: Duration) -> Self {
        self.timeout = timeout;
        self
    }

    /// Change how many times a failed exchange is retried.
    pub fn with_retries(mut self, retries: u32) -> Self {
        self.retries = retries;
        self
    }

    /// The port, e.g. to inject raw bytes in a test.
    pub fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    /// Send `req` and wait for its reply (all commands here are idempotent, so retrying is safe).
    pub fn transact(&mut self, req: &Request) -> Result<Reply, RoboclawError> {
        let mut last = RoboclawError::Timeout;
        for _ in 0..=self.retries {
            match self.once(req) {
                Ok(r) => return Ok(r),
                Err(e @ (RoboclawError::BadAddress(_) | RoboclawError::Io(_))) => return Err(e),
                Err(e) => last = e,
            }
        }
        Err(last)
    }

    fn once(&mut self, req: &Request) -> Result<Reply, RoboclawError> {
        super::check_addr(self.address)?;
        // A late reply to an earlier request must not be read as this one's.
        let _ = self.port.clear(ClearBuffer::Input);
        self.buf.clear();
        encode_request(self.address, req, &mut self.buf)?;
        self.port
            .write_all(&self.buf)
            .map_err(|e| RoboclawError::Io(e.kind()))?;
        let want = req.reply_len();
        let mut reply = [0u8; super::VERSION_MAX + 2];
        let mut got = 0;
        let deadline = Instant::now() + self.timeout;
        while !super::reply_complete(req, &reply[..got]) {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(RoboclawError::Timeout);
            }
            let _ = self.port.set_timeout(left);
            // A version's length is known only at its end: read it a byte at a time.
            let upto = if *req == Request::ReadVersion {
                got + 1
            } else {
                want
            };
            match self.port.read(&mut reply[got..upto]) {
                Ok(0) => return Err(RoboclawError::Io(ErrorKind::UnexpectedEof)),
                Ok(n) => got += n,
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => {}
                Err(e) => return Err(RoboclawError::Io(e.kind())),
            }
        }
        parse_reply(self.address, req, &reply[..got])
    }

    fn ack(&mut self, req: Request) -> Result<(), RoboclawError> {
        match self.transact(&req)? {
            Reply::Ack => Ok(()),
            _ => Err(RoboclawError::Length),
        }
    }

    /// Duty of M1, −1…1.
    pub fn duty_m1(&mut self, d: f64) -> Result<(), RoboclawError> {
        self.ack(Request::DutyM1(duty(d)))
    }

    /// Duty of M2, −1…1.
    pub fn duty_m2(&mut self, d: f64) -> Result<(), RoboclawError> {
        self.ack(Request::DutyM2(duty(d)))
    }

    /// Duties of both motors in one packet, −1…1.
    pub fn duty_both(&mut self, m1: f64, m2: f64) -> Result<(), RoboclawError> {
        self.ack(Request::DutyM1M2(duty(m1), duty(m2)))
    }

    /// The Roboclaw's own serial timeout (rounded to 100 ms, at most 25.5 s; zero disables it).
    pub fn set_serial_timeout(&mut self, t: Duration) -> Result<(), RoboclawError> {
        let tenths = (t.as_secs_f64() * 10.0).round().clamp(0.0, 255.0) as u8;
        self.ack(Request::SetSerialTimeout(tenths))
    }

    /// Encoder count and status of M1 (`m2 = false`) or M2.
    pub fn encoder(&mut self, m2: bool) -> Result<(i32, u8), RoboclawError> {
        let req = if m2 {
            Request::ReadEncoderM2
        } else {
            Request::ReadEncoderM1
        };
        match self.transact(&req)? {
            Reply::Encoder { count, status } => Ok((count, status)),
            _ => Err(RoboclawError::Length),
        }
    }

    /// Main battery voltage, V.
    pub fn main_battery(&mut self) -> Result<f64, RoboclawError> {
        match self.transact(&Request::ReadMainBattery)? {
            Reply::MainBattery(v) => Ok(f64::from(v) / 10.0),
            _ => Err(RoboclawError::Length),
        }
    }

    /// Firmware version text, e.g. `USB Roboclaw 2x7a v4.1.34`.
    pub fn version(&mut self) -> Result<String, RoboclawError> {
        match self.transact(&Request::ReadVersion)? {
            Reply::Version { text, len } => {
                Ok(String::from_utf8_lossy(&text[..usize::from(len)]).into_owned())
            }
            _ => Err(RoboclawError::Length),
        }
    }

    /// Status bits (`STATUS_*`).
    pub fn status(&mut self) -> Result<u32, RoboclawError> {
        match self.transact(&Request::ReadStatus)? {
            Reply::Status(s) => Ok(s),
            _ => Err(RoboclawError::Length),
        }
    }
}
