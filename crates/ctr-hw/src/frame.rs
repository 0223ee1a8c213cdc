//! The classic CAN frame used everywhere in the crate (11-bit id, up to 8 bytes, `Copy`, no heap).
//!
//! [`Frame`] also implements [`embedded_can::Frame`], so it can be handed to code written against the
//! embedded-hal CAN traits: standard (11-bit) data frames only; the trait's constructors return `None` for an
//! extended id, more than 8 data bytes or a remote (RTR) frame, which this type does not represent. The
//! inherent methods keep their names and types and win in method calls (`Frame::new` returns a `Result`,
//! `f.id()` a `u16`); reach the trait's by path (`embedded_can::Frame::id(&f)`) or through a generic
//! `F: embedded_can::Frame`.

use crate::error::HwError;
use std::fmt;

/// A classic CAN data frame with an 11-bit identifier.
///
/// Plain value: building one never allocates. Bytes beyond `len` are always zero.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Frame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// Builds a frame. Errors when `id > 0x7FF` or `data.len() > 8`.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, HwError> {
        if id > 0x7FF || data.len() > 8 {
            return Err(HwError::InvalidFrame {
                id: u32::from(id),
                len: data.len(),
            });
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Ok(Frame {
            id,
            len: data.len() as u8,
            data: d,
        })
    }

    /// Builds a frame from a full 8-byte array and a length (clamped to 8); the id is masked to 11 bits.
    pub const fn from_array(id: u16, data: [u8; 8], len: u8) -> Self {
        let len = if len > 8 { 8 } else { len };
        let mut d = [0u8; 8];
        let mut i = 0;
        while i < len as usize {
            d[i] = data[i];
            i += 1;
        }
        Frame {
            id: id & 0x7FF,
            len,
            data: d,
        }
    }

    /// The 11-bit identifier (COB-ID).
    pub const fn id(&self) -> u16 {
        self.id
    }

    /// The data length (0..=8).
    pub const fn len(&self) -> usize {
        self.len as usize
    }

    /// True when the frame has no data bytes.
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// The data as a zero-padded 8-byte array.
    pub const fn data8(&self) -> [u8; 8] {
        self.data
    }

    /// The node id part of a pre-defined-connection-set COB-ID (`id & 0x7F`).
    pub const fn node(&self) -> u8 {
        (self.id & 0x7F) as u8
    }

    /// The function code part of the COB-ID (`id & 0x780`).
    pub const fn function(&self) -> u16 {
        self.id & 0x780
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// candump style: `601#4018100100000000`.
impl fmt::Display for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// Standard (11-bit) data frames only: no extended ids, no remote frames. Never allocates.
impl embedded_can::Frame for Frame {
    /// A data frame; `None` for an extended id or more than 8 data bytes.
    fn new(id: impl Into<embedded_can::Id>, data: &[u8]) -> Option<Self> {
        match id.into() {
            embedded_can::Id::Standard(sid) => Frame::new(sid.as_raw(), data).ok(),
            embedded_can::Id::Extended(_) => None,
        }
    }

    /// Always `None`: remote (RTR) frames are not represented (CANopen does not need them).
    fn new_remote(_id: impl Into<embedded_can::Id>, _dlc: usize) -> Option<Self> {
        None
    }

    fn is_extended(&self) -> bool {
        false
    }

    fn is_remote_frame(&self) -> bool {
        false
    }

    fn id(&self) -> embedded_can::Id {
        // `self.id` is at most 0x7FF by construction (`new` checks it, `from_array` masks it).
        embedded_can::StandardId::new(self.id)
            .unwrap_or(embedded_can::StandardId::MAX)
            .into()
    }

    fn dlc(&self) -> usize {
        self.len as usize
    }

    fn data(&self) -> &[u8] {
        Frame::data(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::{ExtendedId, Frame as _, Id, StandardId};

    #[test]
    fn builds_and_formats() {
        let f = Frame::new(0x601, &[0x40, 0x18, 0x10, 0x01]).unwrap();
        assert_eq!(f.to_string(), "601#40181001");
        assert_eq!(f.node(), 1);
        assert_eq!(f.function(), 0x600);
        assert_eq!(f.data8(), [0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]);
        assert!(Frame::new(0x800, &[]).is_err());
        assert!(Frame::new(0x1, &[0; 9]).is_err());
        assert!(Frame::new(0x80, &[]).unwrap().is_empty());
        assert_eq!(Frame::from_array(0xFFFF, [1; 8], 12).len(), 8);
    }

    #[test]
    fn embedded_can_round_trip() {
        let id = StandardId::new(0x601).unwrap();
        let f: Frame = embedded_can::Frame::new(id, &[0x40, 0x18, 0x10, 0x01]).unwrap();
        assert_eq!(f, Frame::new(0x601, &[0x40, 0x18, 0x10, 0x01]).unwrap());
        assert_eq!(embedded_can::Frame::id(&f), Id::Standard(id));
        assert_eq!(f.dlc(), 4);
        assert_eq!(embedded_can::Frame::data(&f), &[0x40, 0x18, 0x10, 0x01]);
        assert!(f.is_standard() && !f.is_extended());
        assert!(f.is_data_frame() && !f.is_remote_frame());
        // Through a generic function, as embedded-hal code would use it.
        fn rebuild<F: embedded_can::Frame>(f: &F) -> Option<F> {
            F::new(f.id(), f.data())
        }
        assert_eq!(rebuild(&f), Some(f));
        let max = Frame::from_array(0x7FF, [0xAA; 8], 8);
        assert_eq!(embedded_can::Frame::id(&max), Id::Standard(StandardId::MAX));
        assert_eq!(rebuild(&max), Some(max));
        let empty: Frame = embedded_can::Frame::new(StandardId::ZERO, &[]).unwrap();
        assert_eq!((empty.id(), empty.dlc()), (0, 0));
    }

    #[test]
    fn embedded_can_refuses_what_the_frame_cannot_hold() {
        let ext = ExtendedId::new(0x601).unwrap();
        assert_eq!(<Frame as embedded_can::Frame>::new(ext, &[1, 2]), None);
        let sid = StandardId::new(0x601).unwrap();
        assert_eq!(<Frame as embedded_can::Frame>::new(sid, &[0; 9]), None);
        assert!(<Frame as embedded_can::Frame>::new(sid, &[0; 8]).is_some());
        assert_eq!(Frame::new_remote(sid, 0), None);
    }
}
