//! Consistent Overhead Byte Stuffing: frames without zero bytes, so `0x00` delimits them.
//!
//! ```text
//!  data:     11 22 00 33            (may contain zeros)
//!  encoded:  03 11 22 02 33 00      (code byte = distance to the next zero; 00 ends the frame)
//! ```
//!
//! A receiver that starts mid-stream or sees garbage drops bytes up to the
//! next `0x00` and is in sync again: that is the whole point of using it on a
//! serial line.

/// Why a COBS block could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum CobsError {
    /// A zero byte inside the encoded data.
    ZeroInFrame,
    /// A code byte points past the end of the frame.
    Truncated,
    /// The decoded data does not fit the output buffer.
    Overflow,
}

impl core::fmt::Display for CobsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::ZeroInFrame => "zero byte inside a COBS frame",
            Self::Truncated => "COBS frame truncated",
            Self::Overflow => "COBS frame longer than the buffer",
        })
    }
}

impl core::error::Error for CobsError {}

/// Most bytes `n` data bytes can take once encoded, delimiter included.
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 2
}

#[cfg(any(feature = "std", test))]
/// Append the COBS encoding of `data` and a trailing `0x00` delimiter to `out`.
pub fn encode(data: &[u8], out: &mut Vec<u8>) {
    let mut code_at = out.len();
    out.push(0);
    let mut code: u8 = 1;
    for &b in data {
        if b == 0 {
            out[code_at] = code;
            code_at = out.len();
            out.push(0);
            code = 1;
        } else {
            out.push(b);
            code += 1;
            if code == 0xFF {
                out[code_at] = code;
                code_at = out.len();
                out.push(0);
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out.push(0);
}

/// Write the COBS encoding of `data` and its `0x00` delimiter into `out`; returns the length.
///
/// The allocation-free form of `encode`, for firmware-style code with a
/// fixed buffer; an `out` shorter than [`max_encoded_len`] may not fit.
pub fn encode_to_slice(data: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    let mut code_at = 0;
    let mut n = 1;
    let mut code: u8 = 1;
    let put = |out: &mut [u8], i: usize, b: u8| -> Result<(), CobsError> {
        *out.get_mut(i).ok_or(CobsError::Overflow)? = b;
        Ok(())
    };
    put(out, 0, 0)?;
    for &b in data {
        if b == 0 {
            put(out, code_at, code)?;
            code_at = n;
            put(out, n, 0)?;
            n += 1;
            code = 1;
        } else {
            put(out, n, b)?;
            n += 1;
            code += 1;
            if code == 0xFF {
                put(out, code_at, code)?;
                code_at = n;
                put(out, n, 0)?;
                n += 1;
                code = 1;
            }
        }
    }
    put(out, code_at, code)?;
    put(out, n, 0)?;
    Ok(n + 1)
}

/// Decode one encoded frame (without its delimiter) into `out`; returns the decoded length.
pub fn decode(src: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    let mut i = 0;
    let mut n = 0;
    while i < src.len() {
        let code = src[i];
        if code == 0 {
            return Err(CobsError::ZeroInFrame);
        }
        i += 1;
        let run = usize::from(code) - 1;
        let block = src.get(i..i + run).ok_or(CobsError::Truncated)?;
        if block.contains(&0) {
            return Err(CobsError::ZeroInFrame);
        }
        out.get_mut(n..n + run)
            .ok_or(CobsError::Overflow)?
            .copy_from_slice(block);
        n += run;
        i += run;
        if code != 0xFF && i < src.len() {
            *out.get_mut(n).ok_or(CobsError::Overflow)? = 0;
            n += 1;
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn roundtrip(data: &[u8]) -> Vec<u8> {
        let mut enc = Vec::new();
        encode(data, &mut enc);
        assert_eq!(enc.last(), Some(&0));
        assert!(!enc[..enc.len() - 1].contains(&0));
        assert!(enc.len() <= max_encoded_len(data.len()));
        let mut fixed = vec![0xEE; max_encoded_len(data.len())];
        let m = encode_to_slice(data, &mut fixed).unwrap();
        assert_eq!(fixed[..m], enc[..], "the slice encoder agrees");
        assert_eq!(
            encode_to_slice(data, &mut fixed[..m - 1]),
            Err(CobsError::Overflow)
        );
        let mut out = vec![0; data.len() + 1];
        let n = decode(&enc[..enc.len() - 1], &mut out).unwrap();
        out.truncate(n);
        enc
    }

    #[test]
    fn known_vectors() {
        // Vectors from the COBS paper (Cheshire & Baker) / its usual examples.
        assert_eq!(roundtrip(&[0x00]), [0x01, 0x01, 0x00]);
        assert_eq!(roundtrip(&[0x00, 0x00]), [0x01, 0x01, 0x01, 0x00]);
        assert_eq!(
            roundtrip(&[0x11, 0x22, 0x00, 0x33]),
            [0x03, 0x11, 0x22, 0x02, 0x33, 0x00]
        );
        assert_eq!(
            roundtrip(&[0x11, 0x00, 0x00, 0x00]),
            [0x02, 0x11, 0x01, 0x01, 0x01, 0x00]
        );
        assert_eq!(roundtrip(&[]), [0x01, 0x00]);
    }

    #[test]
    fn long_runs() {
        for len in [253, 254, 255, 300, 600] {
            let data: Vec<u8> = (0..len).map(|i| (i % 255 + 1) as u8).collect();
            let mut enc = Vec::new();
            encode(&data, &mut enc);
            let mut out = vec![0; len + 4];
            let n = decode(&enc[..enc.len() - 1], &mut out).unwrap();
            assert_eq!(&out[..n], &data[..]);
        }
    }

    #[test]
    fn bad_input() {
        let mut out = [0u8; 8];
        assert_eq!(decode(&[0x05, 0x11], &mut out), Err(CobsError::Truncated));
        assert_eq!(
            decode(&[0x03, 0x00, 0x11], &mut out),
            Err(CobsError::ZeroInFrame)
        );
        assert_eq!(decode(&[0xFF; 20], &mut out), Err(CobsError::Truncated));
        let mut tiny = [0u8; 1];
        assert_eq!(decode(&[0x03, 1, 2], &mut tiny), Err(CobsError::Overflow));
    }
}
