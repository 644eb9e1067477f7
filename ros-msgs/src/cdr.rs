//! Plain CDR (XCDR1), little-endian, as ROS 2's rmw implementations put it
//! on the wire and in MCAP files:
//!
//! ```text
//! +----+----+----+----+------------------------------------------+
//! | 00 | 01 | 00 | 00 | fields in order, each aligned to its own |
//! |  encapsulation    | size, offsets counted after these 4 bytes|
//! +----+----+----+----+------------------------------------------+
//! string   = u32 length (with the NUL) · bytes · NUL
//! T[]      = u32 count · elements      T[N] = N elements, no count
//! bool     = one byte, 0 or 1
//! ```

/// The encapsulation header of little-endian plain CDR (`CDR_LE`).
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why bytes did not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CdrError {
    /// The message ended before a field did.
    #[error("message truncated at byte {0}")]
    Truncated(usize),
    /// The encapsulation is not little-endian plain CDR.
    #[error("unsupported CDR encapsulation {0:02x?}")]
    Encapsulation([u8; 2]),
    /// A string is not NUL-terminated UTF-8.
    #[error("malformed string at byte {0}")]
    BadString(usize),
    /// A boolean byte other than 0 or 1.
    #[error("invalid bool at byte {0}")]
    BadBool(usize),
    /// A sequence claims more elements than the message has bytes.
    #[error("sequence length {0} longer than the message")]
    TooLong(u32),
}

/// Writes one CDR message into a buffer it reuses.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// An empty writer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Start a message: clears the buffer (keeping its capacity) and writes the header.
    pub fn begin(&mut self) -> &mut Self {
        self.buf.clear();
        self.buf.extend_from_slice(&CDR_LE);
        self
    }

    /// The message so far, header included.
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }

    fn align(&mut self, n: usize) {
        // Offsets count from the end of the encapsulation header.
        let pos = self.buf.len() - CDR_LE.len();
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// A `uint8`/`byte`/`char`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// An `int8`.
    pub fn i8(&mut self, v: i8) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `bool`.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// The count of a sequence.
    pub fn len(&mut self, n: usize) {
        // A message is far below 4 GiB; saturating keeps a bug from panicking.
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// A `float64[]`.
    pub fn f64_seq(&mut self, v: &[f64]) {
        self.len(v.len());
        v.iter().for_each(|x| self.f64(*x));
    }

    /// A `float32[]`.
    pub fn f32_seq(&mut self, v: &[f32]) {
        self.len(v.len());
        v.iter().for_each(|x| self.f32(*x));
    }

    /// A `uint8[]` (bytes, copied at once).
    pub fn u8_seq(&mut self, v: &[u8]) {
        self.len(v.len());
        self.buf.extend_from_slice(v);
    }

    /// A `string[]`.
    pub fn string_seq<S: AsRef<str>>(&mut self, v: &[S]) {
        self.len(v.len());
        v.iter().for_each(|s| self.string(s.as_ref()));
    }
}

/// Reads one CDR message.
#[derive(Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// A reader over a whole message, header included.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        match buf {
            [0x00, 0x01, _, _, ..] => Ok(Self { buf, pos: 4 }),
            [a, b, _, _, ..] => Err(CdrError::Encapsulation([*a, *b])),
            _ => Err(CdrError::Truncated(buf.len())),
        }
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - CDR_LE.len();
        self.pos += (n - rel % n) % n;
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        let end = self.pos + N;
        let bytes = self
            .buf
            .get(self.pos..end)
            .ok_or(CdrError::Truncated(self.pos))?;
        self.pos = end;
        let mut out = [0; N];
        out.copy_from_slice(bytes);
        Ok(out)
    }

    /// A `uint8`.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take::<1>()?[0])
    }

    /// An `int8`.
    pub fn i8(&mut self) -> Result<i8, CdrError> {
        Ok(i8::from_le_bytes(self.take()?))
    }

    /// A `bool`.
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        let at = self.pos;
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(CdrError::BadBool(at)),
        }
    }

    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        self.align(4);
        Ok(i32::from_le_bytes(self.take()?))
    }

    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        self.align(4);
        Ok(u32::from_le_bytes(self.take()?))
    }

    /// A `float32`.
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        self.align(4);
        Ok(f32::from_le_bytes(self.take()?))
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        self.align(8);
        Ok(f64::from_le_bytes(self.take()?))
    }

    /// A sequence count, checked against the bytes left (each element is at least `min` bytes).
    pub fn len(&mut self, min: usize) -> Result<usize, CdrError> {
        let n = self.u32()?;
        let left = self.buf.len().saturating_sub(self.pos);
        let n_us = usize::try_from(n).map_err(|_| CdrError::TooLong(n))?;
        if n_us.saturating_mul(min.max(1)) > left {
            return Err(CdrError::TooLong(n));
        }
        Ok(n_us)
    }

    /// A `string`.
    pub fn string(&mut self) -> Result<String, CdrError> {
        let at = self.pos;
        // On the wire a string is its bytes and a NUL, counted like a `uint8[]`.
        let bytes = self.u8_seq()?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map(str::to_owned)
                .map_err(|_| CdrError::BadString(at)),
            _ => Err(CdrError::BadString(at)),
        }
    }

    /// A `float64[]`.
    pub fn f64_seq(&mut self) -> Result<Vec<f64>, CdrError> {
        let n = self.len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }

    /// A `float32[]`.
    pub fn f32_seq(&mut self) -> Result<Vec<f32>, CdrError> {
        let n = self.len(4)?;
        (0..n).map(|_| self.f32()).collect()
    }

    /// A `uint8[]`, borrowed from the message.
    pub fn u8_seq(&mut self) -> Result<&'a [u8], CdrError> {
        let n = self.len(1)?;
        let bytes = self
            .buf
            .get(self.pos..self.pos + n)
            .ok_or(CdrError::Truncated(self.pos))?;
        self.pos += n;
        Ok(bytes)
    }

    /// A `string[]`.
    pub fn string_seq(&mut self) -> Result<Vec<String>, CdrError> {
        let n = self.len(5)?;
        (0..n).map(|_| self.string()).collect()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn fields_align_from_after_the_header() {
        let mut w = CdrWriter::new();
        w.begin().u8(7);
        w.f64(1.0);
        // 4 header + 1 byte + 7 pad + 8.
        assert_eq!(w.bytes().len(), 20);
        assert_eq!(&w.bytes()[..5], &[0, 1, 0, 0, 7]);
        assert!(w.bytes()[5..12].iter().all(|b| *b == 0));
        let mut r = CdrReader::new(w.bytes()).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.0);
    }

    #[test]
    fn strings_carry_their_nul_and_count_it() {
        let mut w = CdrWriter::new();
        w.begin().string("ab");
        assert_eq!(&w.bytes()[4..], &[3, 0, 0, 0, b'a', b'b', 0]);
        assert_eq!(CdrReader::new(w.bytes()).unwrap().string().unwrap(), "ab");
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert!(CdrReader::new(&[0, 1]).is_err());
        assert_eq!(
            CdrReader::new(&[0, 0, 0, 0]).err(),
            Some(CdrError::Encapsulation([0, 0]))
        );
        // A sequence claiming a billion doubles in a few bytes.
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0, 0, 0, 0x40, 1, 2]).unwrap();
        assert!(matches!(r.f64_seq(), Err(CdrError::TooLong(_))));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b']).unwrap();
        assert!(matches!(r.string(), Err(CdrError::BadString(_))));
    }
}
