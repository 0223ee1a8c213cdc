//! PDO mapping, the CiA 301 remap sequence, and allocation-free packing/unpacking.

use super::cob;
use crate::error::HwError;
use crate::frame::Frame;

/// One mapped object: `index<<16 | sub<<8 | bit_length`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MapEntry {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Length in bits (8, 16 or 32).
    pub bits: u8,
}

impl MapEntry {
    /// A mapping entry.
    pub const fn new(index: u16, sub: u8, bits: u8) -> Self {
        MapEntry { index, sub, bits }
    }
    /// The 32-bit value written to 0x16xx/0x1Axx:n.
    pub const fn raw(&self) -> u32 {
        ((self.index as u32) << 16) | ((self.sub as u32) << 8) | self.bits as u32
    }
    /// Decodes a 32-bit mapping value.
    pub const fn from_raw(raw: u32) -> Self {
        MapEntry {
            index: (raw >> 16) as u16,
            sub: (raw >> 8) as u8,
            bits: raw as u8,
        }
    }
}

/// A PDO mapping of at most 8 entries and 64 bits, byte-aligned (fixed capacity, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoMapping {
    entries: [MapEntry; 8],
    count: u8,
}

impl PdoMapping {
    /// Validates and builds a mapping. Errors when an entry is not 8/16/32 bits or the total exceeds 64 bits.
    pub fn new(entries: &[MapEntry]) -> Result<Self, HwError> {
        if entries.len() > 8 {
            return Err(HwError::PdoMapping {
                detail: "more than 8 entries",
            });
        }
        let mut total = 0u32;
        let mut e = [MapEntry::default(); 8];
        for (slot, m) in e.iter_mut().zip(entries) {
            if !matches!(m.bits, 8 | 16 | 32) {
                return Err(HwError::PdoMapping {
                    detail: "entry length must be 8, 16 or 32 bits",
                });
            }
            total += u32::from(m.bits);
            *slot = *m;
        }
        if total > 64 {
            return Err(HwError::PdoMapping {
                detail: "mapping exceeds 64 bits",
            });
        }
        Ok(PdoMapping {
            entries: e,
            count: entries.len() as u8,
        })
    }

    /// The entries.
    pub fn entries(&self) -> &[MapEntry] {
        &self.entries[..usize::from(self.count)]
    }

    /// The payload length in bytes.
    pub fn byte_len(&self) -> usize {
        self.entries().iter().map(|e| usize::from(e.bits / 8)).sum()
    }

    /// Packs `values` (one per entry, truncated to each entry's width, little-endian) into a frame on `cob_id`.
    /// Never allocates. Errors when the number of values differs from the number of entries.
    pub fn pack(&self, cob_id: u16, values: &[u32]) -> Result<Frame, HwError> {
        if values.len() != usize::from(self.count) {
            return Err(HwError::PdoMapping {
                detail: "value count differs from mapping",
            });
        }
        let mut d = [0u8; 8];
        let mut off = 0;
        for (e, v) in self.entries().iter().zip(values) {
            let n = usize::from(e.bits / 8);
            d[off..off + n].copy_from_slice(&v.to_le_bytes()[..n]);
            off += n;
        }
        Ok(Frame::from_array(cob_id, d, off as u8))
    }

    /// Unpacks a frame into raw unsigned values (zero-extended); `None` when the frame is shorter than the mapping.
    /// Signed objects are recovered with `as i32` / `as u16 as i16`. Never allocates.
    pub fn unpack(&self, frame: &Frame) -> Option<[u32; 8]> {
        if frame.len() < self.byte_len() {
            return None;
        }
        let d = frame.data8();
        let mut out = [0u32; 8];
        let mut off = 0;
        for (o, e) in out.iter_mut().zip(self.entries()) {
            let n = usize::from(e.bits / 8);
            let mut b = [0u8; 4];
            b[..n].copy_from_slice(&d[off..off + n]);
            *o = u32::from_le_bytes(b);
            off += n;
        }
        Some(out)
    }
}

/// Receive (master to drive) or transmit (drive to master) PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoKind {
    /// RPDO: communication 0x14xx, mapping 0x16xx.
    Rpdo,
    /// TPDO: communication 0x18xx, mapping 0x1Axx.
    Tpdo,
}

/// One SDO write of the remap sequence (at most 4 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoWrite {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Little-endian value bytes.
    pub data: [u8; 4],
    /// Number of bytes.
    pub len: u8,
}

impl SdoWrite {
    fn u32(index: u16, sub: u8, v: u32) -> Self {
        SdoWrite {
            index,
            sub,
            data: v.to_le_bytes(),
            len: 4,
        }
    }
    fn u8(index: u16, sub: u8, v: u8) -> Self {
        SdoWrite {
            index,
            sub,
            data: [v, 0, 0, 0],
            len: 1,
        }
    }
    fn u16(index: u16, sub: u8, v: u16) -> Self {
        let b = v.to_le_bytes();
        SdoWrite {
            index,
            sub,
            data: [b[0], b[1], 0, 0],
            len: 2,
        }
    }
    /// The value bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// Full configuration of one PDO of one node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoConfig {
    /// RPDO or TPDO.
    pub kind: PdoKind,
    /// PDO number 1..=4.
    pub number: u8,
    /// Node id 1..=127.
    pub node: u8,
    /// Transmission type (1..=240 every Nth SYNC, 254/255 event driven).
    pub transmission_type: u8,
    /// TPDO inhibit time in 100 us units (written to 0x18xx:03), if any.
    pub inhibit_100us: Option<u16>,
    /// Mapped objects.
    pub mapping: PdoMapping,
}

impl PdoConfig {
    /// The communication parameter index (0x1400/0x1800 + number-1).
    pub fn comm_index(&self) -> u16 {
        let base = if self.kind == PdoKind::Rpdo {
            0x1400
        } else {
            0x1800
        };
        base + u16::from(self.number.saturating_sub(1))
    }
    /// The mapping parameter index (0x1600/0x1A00 + number-1).
    pub fn map_index(&self) -> u16 {
        self.comm_index() + 0x200
    }
    /// The COB-ID of the PDO frames.
    pub fn cob_id(&self) -> u16 {
        let bases = if self.kind == PdoKind::Rpdo {
            cob::RPDO
        } else {
            cob::TPDO
        };
        bases[usize::from(self.number.clamp(1, 4) - 1)] + u16::from(self.node)
    }
    /// The valid COB-ID value of sub1 (bit 30 "no RTR" set for TPDOs).
    pub fn cob_value(&self) -> u32 {
        let rtr = if self.kind == PdoKind::Tpdo {
            0x4000_0000
        } else {
            0
        };
        u32::from(self.cob_id()) | rtr
    }

    /// The remap sequence (CiA 301, in Pre-operational): invalidate, sub0 = 0, entries, sub0 = k, transmission type
    /// (and inhibit), validate. Allocates (configuration path only).
    pub fn remap_sequence(&self) -> Vec<SdoWrite> {
        let c = self.comm_index();
        let m = self.map_index();
        let mut v = vec![
            SdoWrite::u32(c, 1, self.cob_value() | 0x8000_0000),
            SdoWrite::u8(m, 0, 0),
        ];
        for (i, e) in self.mapping.entries().iter().enumerate() {
            v.push(SdoWrite::u32(m, i as u8 + 1, e.raw()));
        }
        v.push(SdoWrite::u8(m, 0, self.mapping.count));
        v.push(SdoWrite::u8(c, 2, self.transmission_type));
        if let (PdoKind::Tpdo, Some(t)) = (self.kind, self.inhibit_100us) {
            v.push(SdoWrite::u16(c, 3, t));
        }
        v.push(SdoWrite::u32(c, 1, self.cob_value()));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_raw_values() {
        assert_eq!(MapEntry::new(0x6040, 0, 16).raw(), 0x6040_0010);
        assert_eq!(MapEntry::new(0x607A, 0, 32).raw(), 0x607A_0020);
        assert_eq!(
            MapEntry::from_raw(0x6064_0020),
            MapEntry::new(0x6064, 0, 32)
        );
        assert!(PdoMapping::new(&[MapEntry::new(0x6040, 0, 12)]).is_err());
        assert!(PdoMapping::new(&[MapEntry::new(0x607A, 0, 32); 3]).is_err());
        assert!(PdoMapping::new(&[MapEntry::new(0x6061, 0, 8); 9]).is_err());
    }

    #[test]
    fn golden_rpdo_tpdo_frames() {
        let m =
            PdoMapping::new(&[MapEntry::new(0x6040, 0, 16), MapEntry::new(0x607A, 0, 32)]).unwrap();
        let f = m.pack(0x201, &[0x003F, (-2i32) as u32]).unwrap();
        assert_eq!(f.to_string(), "201#3F00FEFFFFFF");
        let v = m.unpack(&f).unwrap();
        assert_eq!(v[0], 0x3F);
        assert_eq!(v[1] as i32, -2);
        assert!(m.pack(0x201, &[1]).is_err());
        let t =
            PdoMapping::new(&[MapEntry::new(0x6041, 0, 16), MapEntry::new(0x6064, 0, 32)]).unwrap();
        let f = Frame::new(0x181, &[0x37, 0x02, 0x10, 0x27, 0, 0]).unwrap();
        let v = t.unpack(&f).unwrap();
        assert_eq!((v[0], v[1] as i32), (0x0237, 10000));
        assert!(t.unpack(&Frame::new(0x181, &[0x37]).unwrap()).is_none());
    }

    #[test]
    fn remap_sequence_follows_cia301() {
        let cfg = PdoConfig {
            kind: PdoKind::Tpdo,
            number: 1,
            node: 3,
            transmission_type: 1,
            inhibit_100us: Some(0),
            mapping: PdoMapping::new(&[MapEntry::new(0x6041, 0, 16), MapEntry::new(0x6064, 0, 32)])
                .unwrap(),
        };
        assert_eq!(cfg.cob_id(), 0x183);
        let s = cfg.remap_sequence();
        let got: Vec<(u16, u8, u32)> = s
            .iter()
            .map(|w| {
                let mut b = [0u8; 4];
                b[..w.bytes().len()].copy_from_slice(w.bytes());
                (w.index, w.sub, u32::from_le_bytes(b))
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (0x1800, 1, 0xC000_0183),
                (0x1A00, 0, 0),
                (0x1A00, 1, 0x6041_0010),
                (0x1A00, 2, 0x6064_0020),
                (0x1A00, 0, 2),
                (0x1800, 2, 1),
                (0x1800, 3, 0),
                (0x1800, 1, 0x4000_0183),
            ]
        );
        let r = PdoConfig {
            kind: PdoKind::Rpdo,
            number: 2,
            ..cfg
        };
        assert_eq!(
            (r.comm_index(), r.map_index(), r.cob_id(), r.cob_value()),
            (0x1401, 0x1601, 0x303, 0x303)
        );
        assert_eq!(r.remap_sequence().len(), 7);
    }
}
