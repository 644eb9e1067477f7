//! The checksum used on the serial wires: CRC-16/XMODEM (arm, Roboclaw; from `arm_protocol::crc`).
//!
//! Table-driven with the table built at compile time, so a frame's CRC
//! costs one lookup per byte and no allocation.

pub use arm_protocol::crc::{crc16_xmodem, crc16_xmodem_update};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_values() {
        // The "check" values of the CRC catalogue for the ASCII string 123456789.
        assert_eq!(crc16_xmodem(b"123456789"), 0x31C3);
    }
}
