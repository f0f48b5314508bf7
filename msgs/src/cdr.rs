//! Little-endian CDR (XCDR1, the encoding ROS 2 and DDS put on the wire) with the 4-byte
//! encapsulation header `00 01 00 00`. Alignment is relative to the first byte after that header.
//! The reader never trusts a length read from the payload: every count is checked against the
//! bytes that remain before anything is allocated.

use crate::DecodeError;

/// Encapsulation header for CDR little-endian, as rmw and MCAP `cdr` channels expect.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Writes a CDR body after the encapsulation header.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    pub fn new() -> Self {
        Self::with_capacity(256)
    }

    pub fn with_capacity(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + 4);
        buf.extend_from_slice(&ENCAPSULATION_LE);
        Self { buf }
    }

    /// Bytes written so far, encapsulation header included.
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buf.len() <= 4
    }

    pub fn finish(self) -> Vec<u8> {
        self.buf
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// Pads so the next element of alignment `n` starts here; returns the absolute offset.
    pub fn align_to(&mut self, n: usize) -> usize {
        self.align(n);
        self.buf.len()
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i64(&mut self, v: i64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A CDR string: u32 length including the terminating NUL, the bytes, the NUL.
    pub fn string(&mut self, s: &str) {
        self.len_prefix(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    fn len_prefix(&mut self, n: usize) {
        // Sequences longer than u32::MAX cannot be expressed in CDR; messages are far smaller.
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    pub fn seq_u8(&mut self, v: &[u8]) {
        self.len_prefix(v.len());
        self.buf.extend_from_slice(v);
    }

    pub fn seq_u32(&mut self, v: &[u32]) {
        self.len_prefix(v.len());
        self.align(4);
        self.buf.extend_from_slice(bytemuck::cast_slice(v));
    }

    pub fn seq_f32(&mut self, v: &[f32]) {
        self.len_prefix(v.len());
        self.align(4);
        self.buf.extend_from_slice(bytemuck::cast_slice(v));
    }

    pub fn seq_f64(&mut self, v: &[f64]) {
        self.len_prefix(v.len());
        self.align(8);
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }

    pub fn seq_string(&mut self, v: &[String]) {
        self.len_prefix(v.len());
        for s in v {
            self.string(s);
        }
    }

    /// Fixed-size array of f64 (no length prefix).
    pub fn array_f64(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    /// Starts a sequence of `n` structs; the caller then writes each element.
    pub fn seq_len(&mut self, n: usize) {
        self.len_prefix(n);
    }
}

/// Reads a CDR body; every accessor checks bounds and returns `DecodeError::Truncated`.
#[derive(Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header and positions the reader on the body.
    pub fn new(buf: &'a [u8]) -> Result<Self, DecodeError> {
        let head = buf.get(..4).ok_or(DecodeError::Truncated {
            offset: 0,
            needed: 4,
        })?;
        if head != ENCAPSULATION_LE {
            return Err(DecodeError::Encapsulation([
                head[0], head[1], head[2], head[3],
            ]));
        }
        Ok(Self { buf, pos: 4 })
    }

    /// Absolute offset of the next byte.
    pub fn position(&self) -> usize {
        self.pos
    }

    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    fn align(&mut self, n: usize) -> Result<(), DecodeError> {
        let rel = self.pos - 4;
        let pad = (n - rel % n) % n;
        self.take(pad).map(|_| ())
    }

    /// Aligns to `n` and returns the absolute offset of the next element.
    pub fn align_to(&mut self, n: usize) -> Result<usize, DecodeError> {
        self.align(n)?;
        Ok(self.pos)
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or(DecodeError::Truncated {
                offset: self.pos,
                needed: n,
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        self.align(N)?;
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take(1)?[0])
    }

    pub fn bool(&mut self) -> Result<bool, DecodeError> {
        let at = self.pos;
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(DecodeError::Invalid {
                offset: at,
                what: format!("bool byte {v}"),
            }),
        }
    }

    pub fn u32(&mut self) -> Result<u32, DecodeError> {
        self.fixed::<4>().map(u32::from_le_bytes)
    }

    pub fn i32(&mut self) -> Result<i32, DecodeError> {
        self.fixed::<4>().map(i32::from_le_bytes)
    }

    pub fn u64(&mut self) -> Result<u64, DecodeError> {
        self.fixed::<8>().map(u64::from_le_bytes)
    }

    pub fn i64(&mut self) -> Result<i64, DecodeError> {
        self.fixed::<8>().map(i64::from_le_bytes)
    }

    pub fn f32(&mut self) -> Result<f32, DecodeError> {
        self.fixed::<4>().map(f32::from_le_bytes)
    }

    pub fn f64(&mut self) -> Result<f64, DecodeError> {
        self.fixed::<8>().map(f64::from_le_bytes)
    }

    /// A sequence length, checked against the bytes left for elements of `elem_size` bytes.
    pub fn seq_len(&mut self, elem_size: usize) -> Result<usize, DecodeError> {
        let at = self.pos;
        let n = self.u32()? as usize;
        if n.saturating_mul(elem_size.max(1)) > self.remaining() {
            return Err(DecodeError::Truncated {
                offset: at,
                needed: n.saturating_mul(elem_size),
            });
        }
        Ok(n)
    }

    pub fn string(&mut self) -> Result<String, DecodeError> {
        let at = self.pos;
        let n = self.seq_len(1)?;
        if n == 0 {
            return Err(DecodeError::Invalid {
                offset: at,
                what: "string without NUL".into(),
            });
        }
        let bytes = self.take(n)?;
        let (text, nul) = bytes.split_at(n - 1);
        if nul != [0] {
            return Err(DecodeError::Invalid {
                offset: at,
                what: "string without NUL".into(),
            });
        }
        String::from_utf8(text.to_vec()).map_err(|_| DecodeError::Invalid {
            offset: at,
            what: "string is not UTF-8".into(),
        })
    }

    pub fn seq_u8(&mut self) -> Result<Vec<u8>, DecodeError> {
        let n = self.seq_len(1)?;
        Ok(self.take(n)?.to_vec())
    }

    /// The raw little-endian bytes of a sequence of 4-byte elements (zero-copy views use this).
    pub fn seq4_bytes(&mut self) -> Result<&'a [u8], DecodeError> {
        let n = self.seq_len(4)?;
        self.align(4)?;
        self.take(n * 4)
    }

    pub fn seq_u32(&mut self) -> Result<Vec<u32>, DecodeError> {
        let b = self.seq4_bytes()?;
        Ok(b.chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    pub fn seq_f32(&mut self) -> Result<Vec<f32>, DecodeError> {
        let b = self.seq4_bytes()?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    pub fn seq_f64(&mut self) -> Result<Vec<f64>, DecodeError> {
        let n = self.seq_len(8)?;
        self.align(8)?;
        let b = self.take(n * 8)?;
        Ok(b.chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect())
    }

    pub fn seq_string(&mut self) -> Result<Vec<String>, DecodeError> {
        // A string takes at least 5 bytes (length and NUL).
        let n = self.seq_len(5)?;
        (0..n).map(|_| self.string()).collect()
    }

    pub fn array_f64<const N: usize>(&mut self) -> Result<[f64; N], DecodeError> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f64()?;
        }
        Ok(a)
    }

    /// Refuses trailing bytes beyond CDR's final padding (a foreign or corrupt payload).
    pub fn finish(self) -> Result<(), DecodeError> {
        if self.remaining() > 7 {
            return Err(DecodeError::Trailing {
                bytes: self.remaining(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_the_body() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        w.string("ab");
        let b = w.finish();
        // header 4, u8 at 4, pad to body offset 8 -> absolute 12, f64, string len at 20.
        assert_eq!(&b[..5], &[0, 1, 0, 0, 7]);
        assert_eq!(
            f64::from_le_bytes(b[12..20].try_into().expect("8 bytes")),
            1.5
        );
        assert_eq!(&b[20..27], &[3, 0, 0, 0, b'a', b'b', 0]);
        let mut r = CdrReader::new(&b).expect("header");
        assert_eq!(r.u8().expect("u8"), 7);
        assert_eq!(r.f64().expect("f64"), 1.5);
        assert_eq!(r.string().expect("string"), "ab");
        r.finish().expect("no trailing bytes");
    }

    #[test]
    fn huge_length_is_refused_before_allocating() {
        let mut b = ENCAPSULATION_LE.to_vec();
        b.extend_from_slice(&u32::MAX.to_le_bytes());
        let mut r = CdrReader::new(&b).expect("header");
        assert!(matches!(r.seq_f32(), Err(DecodeError::Truncated { .. })));
    }
}
