//! CRC-16/XMODEM, the checksum of the arm protocol (and of the Roboclaw's packet serial).
//!
//! Table-driven with the table built at compile time: one lookup per byte, no allocation.

/// CRC-16/XMODEM: poly 0x1021, init 0, no reflection, no final XOR.
pub const fn crc16_xmodem(data: &[u8]) -> u16 {
    crc16_xmodem_update(0, data)
}

/// Continue a CRC-16/XMODEM over more bytes (for CRCs spanning request and reply).
pub const fn crc16_xmodem_update(mut crc: u16, data: &[u8]) -> u16 {
    let mut i = 0;
    while i < data.len() {
        let idx = ((crc >> 8) as u8 ^ data[i]) as usize;
        crc = (crc << 8) ^ CRC16_TABLE[idx];
        i += 1;
    }
    crc
}

const CRC16_TABLE: [u16; 256] = {
    let mut t = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = (i as u16) << 8;
        let mut k = 0;
        while k < 8 {
            c = if c & 0x8000 != 0 {
                (c << 1) ^ 0x1021
            } else {
                c << 1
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
        // The "check" value of the CRC catalogue for the ASCII string 123456789.
        assert_eq!(crc16_xmodem(b"123456789"), 0x31C3);
        assert_eq!(crc16_xmodem(b""), 0);
    }

    #[test]
    fn update_is_concatenation() {
        let a = crc16_xmodem_update(crc16_xmodem(b"1234"), b"56789");
        assert_eq!(a, crc16_xmodem(b"123456789"));
    }
}
