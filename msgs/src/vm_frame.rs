//! The zero-copy layout of a VmFrame: its CDR bytes are a small prefix (header, beat, flag,
//! array length) followed by the `f32` array itself, 4-byte aligned. A publisher writes the
//! prefix and lets the solver fill the array in place; a subscriber reads it in place.

use std::borrow::Cow;

use crate::cdr::{CdrReader, CdrWriter};
use crate::{Cdr, DecodeError, Header, Message, VmFrame};

/// The bytes before the Vm array, and where the array starts.
#[derive(Debug, Clone)]
pub struct VmFramePrefix {
    pub bytes: Vec<u8>,
    /// Where the header's `wall_time_ns` sits, so it can be stamped at the moment of sending.
    wall_time_at: usize,
}

impl VmFramePrefix {
    pub fn new(header: &Header, beat: u32, final_frame: bool, cells: usize) -> Self {
        let mut w = CdrWriter::new();
        // Header::write_cdr's field order, keeping the offset of the wall time.
        w.string(&header.schema);
        w.string(&header.session);
        w.u64(header.sequence);
        w.f64(header.sim_time_ms);
        let wall_time_at = w.align_to(8);
        w.i64(header.wall_time_ns);
        w.string(&header.source_node);
        w.u32(beat);
        w.bool(final_frame);
        w.seq_len(cells);
        // The length prefix is 4-aligned, so the f32 array follows with no padding.
        Self {
            bytes: w.finish(),
            wall_time_at,
        }
    }

    /// Overwrites the header's wall time in a payload laid out by `split`.
    pub fn stamp_wall_time(&self, buf: &mut [u8], wall_time_ns: i64) {
        if let Some(field) = buf.get_mut(self.wall_time_at..self.wall_time_at + 8) {
            field.copy_from_slice(&wall_time_ns.to_le_bytes());
        }
    }

    /// Total payload length for `cells` values.
    pub fn payload_len(&self, cells: usize) -> usize {
        self.bytes.len() + 4 * cells
    }

    /// Writes the prefix into `buf` and returns the (aligned) array region to fill, or
    /// `None` when `buf` has the wrong size or is not 4-byte aligned.
    pub fn split<'b>(&self, buf: &'b mut [u8]) -> Option<&'b mut [f32]> {
        let (head, tail) = buf.split_at_mut_checked(self.bytes.len())?;
        head.copy_from_slice(&self.bytes);
        bytemuck::try_cast_slice_mut(tail).ok()
    }
}

/// A decoded view of a VmFrame payload that borrows the array when it is aligned.
#[derive(Debug)]
pub struct VmFrameView<'a> {
    pub header: Header,
    pub beat: u32,
    pub final_frame: bool,
    raw: &'a [u8],
}

impl<'a> VmFrameView<'a> {
    pub fn parse(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        let found = crate::peek_schema(bytes)?;
        if found != VmFrame::schema_id() {
            return Err(DecodeError::ForeignSchema {
                expected: VmFrame::schema_id(),
                found,
            });
        }
        let mut r = CdrReader::new(bytes)?;
        let header = Header::read_cdr(&mut r)?;
        let beat = r.u32()?;
        let final_frame = r.bool()?;
        let raw = r.seq4_bytes()?;
        r.finish()?;
        Ok(Self {
            header,
            beat,
            final_frame,
            raw,
        })
    }

    pub fn len(&self) -> usize {
        self.raw.len() / 4
    }

    pub fn is_empty(&self) -> bool {
        self.raw.is_empty()
    }

    /// The Vm array: borrowed from the payload (shared memory) when aligned, else copied.
    pub fn vm_mv(&self) -> Cow<'a, [f32]> {
        match bytemuck::try_cast_slice(self.raw) {
            Ok(s) => Cow::Borrowed(s),
            Err(_) => Cow::Owned(
                self.raw
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            ),
        }
    }

    /// Whether `vm_mv` will borrow (the zero-copy path) rather than copy.
    pub fn is_zero_copy(&self) -> bool {
        bytemuck::try_cast_slice::<u8, f32>(self.raw).is_ok()
    }

    pub fn to_owned_frame(&self) -> VmFrame {
        VmFrame {
            header: self.header.clone(),
            beat: self.beat,
            final_frame: self.final_frame,
            vm_mv: self.vm_mv().into_owned(),
        }
    }
}
