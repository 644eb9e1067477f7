//! Checksums used on the wires: CRC-16/XMODEM (arm, Roboclaw; from `arm_protocol::crc`) and CRC-32 (vehicle link).
//!
//! Both are table-driven with tables built at compile time, so a frame's CRC
//! costs one lookup per byte and no allocation.

pub use arm_protocol::crc::{crc16_xmodem, crc16_xmodem_update};

/// CRC-32/ISO-HDLC (the zlib/Ethernet CRC): reflected poly 0xEDB88320, init and final XOR 0xFFFFFFFF.
pub const fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    let mut i = 0;
    while i < data.len() {
        crc = (crc >> 8) ^ CRC32_TABLE[((crc as u8) ^ data[i]) as usize];
        i += 1;
    }
    !crc
}

const CRC32_TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_values() {
        // The "check" values of the CRC catalogue for the ASCII string 123456789.
        assert_eq!(crc16_xmodem(b"123456789"), 0x31C3);
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
