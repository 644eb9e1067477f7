//! The project's own types (package `teleop_msgs`), where no standard message fits.

use crate::{CdrError, CdrReader, CdrWriter, HEADER, Header, Message, TIME};

/// `teleop_msgs/Grip`: the handle's grip sensor, with its lost-signal state.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Grip {
    /// Stamp and frame.
    pub header: Header,
    /// [`Grip::HELD`], [`Grip::RELEASED`] or [`Grip::LOST`].
    pub state: i8,
}

impl Grip {
    /// Held.
    pub const HELD: i8 = 1;
    /// Released.
    pub const RELEASED: i8 = 0;
    /// The sensor's signal is lost.
    pub const LOST: i8 = -1;

    /// The state of `Some(held)` / `None`.
    pub fn state_of(grip: Option<bool>) -> i8 {
        match grip {
            Some(true) => Self::HELD,
            Some(false) => Self::RELEASED,
            None => Self::LOST,
        }
    }

    /// Back to `Some(held)` / `None` (any other value counts as lost).
    pub fn grip(&self) -> Option<bool> {
        match self.state {
            Self::HELD => Some(true),
            Self::RELEASED => Some(false),
            _ => None,
        }
    }
}

impl Message for Grip {
    const NAME: &'static str = "teleop_msgs/msg/Grip";
    const BODY: &'static str =
        "int8 HELD=1\nint8 RELEASED=0\nint8 LOST=-1\nstd_msgs/Header header\nint8 state\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.i8(self.state);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            state: r.i8()?,
        })
    }
}

/// `teleop_msgs/MotorDuty`: what the arm's motors were told this tick.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MotorDuty {
    /// Stamp and frame.
    pub header: Header,
    /// Normalised duty per joint, −1…1.
    pub duty: [f64; 3],
    /// Which duties saturated.
    pub saturated: [bool; 3],
    /// The motors are enabled.
    pub enabled: bool,
    /// The force clamp cut the sum of the terms this tick.
    pub force_clamped: bool,
}

impl Message for MotorDuty {
    const NAME: &'static str = "teleop_msgs/msg/MotorDuty";
    const BODY: &'static str = "std_msgs/Header header\nfloat64[3] duty\nbool[3] saturated\nbool enabled\nbool force_clamped\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.duty.iter().for_each(|d| w.f64(*d));
        self.saturated.iter().for_each(|s| w.bool(*s));
        w.bool(self.enabled);
        w.bool(self.force_clamped);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let duty = [r.f64()?, r.f64()?, r.f64()?];
        let saturated = [r.bool()?, r.bool()?, r.bool()?];
        Ok(Self {
            header,
            duty,
            saturated,
            enabled: r.bool()?,
            force_clamped: r.bool()?,
        })
    }
}

/// `teleop_msgs/SpeedLimit`: the speed governor's cap toward an obstacle in
/// the direction of travel (`mode.governor`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SpeedLimit {
    /// Stamp and frame.
    pub header: Header,
    /// An obstacle faces the direction of travel and the limit applies.
    pub active: bool,
    /// Largest speed toward it, m/s (+inf when not active).
    pub limit: f64,
    /// The sensor that sets it (−1 when not active).
    pub sensor: i8,
    /// Its distance, m (+inf when not active).
    pub distance: f64,
}

impl Message for SpeedLimit {
    const NAME: &'static str = "teleop_msgs/msg/SpeedLimit";
    const BODY: &'static str =
        "std_msgs/Header header\nbool active\nfloat64 limit\nint8 sensor\nfloat64 distance\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.bool(self.active);
        w.f64(self.limit);
        w.i8(self.sensor);
        w.f64(self.distance);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            active: r.bool()?,
            limit: r.f64()?,
            sensor: r.i8()?,
            distance: r.f64()?,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn grip_and_duty_round_trip() {
        for g in [Some(true), Some(false), None] {
            let m = Grip {
                header: Header::default(),
                state: Grip::state_of(g),
            };
            let mut w = CdrWriter::new();
            assert_eq!(Grip::decode(m.encode(&mut w)).unwrap().grip(), g);
        }
        let m = MotorDuty {
            header: Header::default(),
            duty: [0.5, -1.0, 0.0],
            saturated: [false, true, false],
            enabled: true,
            force_clamped: false,
        };
        let mut w = CdrWriter::new();
        assert_eq!(MotorDuty::decode(m.encode(&mut w)).unwrap(), m);
        let m = SpeedLimit {
            header: Header::default(),
            active: true,
            limit: 0.75,
            sensor: 0,
            distance: 1.2,
        };
        assert_eq!(SpeedLimit::decode(m.encode(&mut w)).unwrap(), m);
    }
}
