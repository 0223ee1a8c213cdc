//! EMCY decoding: EPOS4 error codes by name, unknown codes by class with the raw bytes.

use super::cob;
use crate::frame::Frame;
use std::fmt;

/// A decoded emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    /// Producing node.
    pub node: u8,
    /// Error code (0x0000 = error reset / no error).
    pub code: u16,
    /// Error register (0x1001).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
    /// The raw 8 bytes.
    pub raw: [u8; 8],
}

impl Emcy {
    /// Decodes an EMCY frame (`0x080+n`, 8 bytes; shorter frames are zero-padded). `None` for other frames and SYNC.
    pub fn decode(frame: &Frame) -> Option<Self> {
        if frame.function() != cob::EMCY || frame.node() == 0 {
            return None;
        }
        let d = frame.data8();
        Some(Emcy {
            node: frame.node(),
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            vendor: [d[3], d[4], d[5], d[6], d[7]],
            raw: d,
        })
    }

    /// Encodes an EMCY frame (used by the simulator).
    pub fn frame(node: u8, code: u16, register: u8, vendor: [u8; 5]) -> Frame {
        let c = code.to_le_bytes();
        Frame::from_array(
            cob::EMCY + u16::from(node),
            [
                c[0], c[1], register, vendor[0], vendor[1], vendor[2], vendor[3], vendor[4],
            ],
            8,
        )
    }

    /// True for the "error reset / no error" message.
    pub fn is_reset(&self) -> bool {
        self.code == 0
    }

    /// The EPOS4/CiA 301 name of the code, if known.
    pub fn name(&self) -> Option<&'static str> {
        emcy_name(self.code)
    }

    /// The class (high byte) of the code.
    pub fn class(&self) -> &'static str {
        emcy_class(self.code)
    }
}

impl fmt::Display for Emcy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(n) => write!(
                f,
                "EMCY 0x{:04X} {n} (register 0x{:02X})",
                self.code, self.register
            ),
            None => {
                write!(
                    f,
                    "EMCY 0x{:04X} unknown, class {} raw",
                    self.code,
                    self.class()
                )?;
                for b in self.raw {
                    write!(f, " {b:02X}")?;
                }
                Ok(())
            }
        }
    }
}

/// Name of a known EPOS4 / CiA 301 EMCY error code.
pub fn emcy_name(code: u16) -> Option<&'static str> {
    Some(match code {
        0x0000 => "no error / error reset",
        0x1000 => "generic error",
        0x2310 => "over-current",
        0x3210 => "over-voltage",
        0x3220 => "under-voltage",
        0x4210 => "over-temperature",
        0x5113 => "supply voltage (+5 V) too low",
        0x5114 => "supply output voltage too low",
        0x6100 => "internal software error",
        0x6320 => "software parameter error",
        0x7320 => "position sensor error",
        0x8110 => "CAN overrun (objects lost)",
        0x8111 => "CAN overrun",
        0x8120 => "CAN passive mode",
        0x8130 => "heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN PDO COB-ID collision",
        0x81FD => "CAN bus off",
        0x81FE => "CAN Rx queue overflow",
        0x81FF => "CAN Tx queue overflow",
        0x8210 => "CAN PDO length error",
        0x8220 => "PDO length exceeded",
        0x8611 => "following error",
        _ => return None,
    })
}

/// Class of an EMCY error code (by its high byte, CiA 301).
pub fn emcy_class(code: u16) -> &'static str {
    match code >> 8 {
        0x00 => "error reset / no error",
        0x10 => "generic",
        0x20..=0x23 => "current",
        0x30..=0x33 => "voltage",
        0x40..=0x42 => "temperature",
        0x50 => "device hardware",
        0x60..=0x63 => "device software",
        0x70 => "additional modules",
        0x80..=0x82 => "monitoring / communication",
        0x83..=0x8F => "monitoring / control",
        0x90 => "external error",
        0xF0 => "additional functions",
        0xFF => "device specific",
        _ => "unknown class",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_emcy() {
        let f = Emcy::frame(2, 0x8611, 0x21, [0; 5]);
        assert_eq!(f.to_string(), "082#1186210000000000");
        let e = Emcy::decode(&f).unwrap();
        assert_eq!((e.node, e.code, e.register), (2, 0x8611, 0x21));
        assert_eq!(e.name(), Some("following error"));
        assert!(e.to_string().contains("following error"));
        let u =
            Emcy::decode(&Frame::new(0x085, &[0x34, 0xFF, 0x01, 9, 8, 7, 6, 5]).unwrap()).unwrap();
        assert_eq!(u.name(), None);
        assert_eq!(u.class(), "device specific");
        assert_eq!(
            u.to_string(),
            "EMCY 0xFF34 unknown, class device specific raw 34 FF 01 09 08 07 06 05"
        );
        assert_eq!(emcy_class(0x2399), "current");
        assert!(
            Emcy::decode(&Frame::new(0x080, &[]).unwrap()).is_none(),
            "SYNC is not EMCY"
        );
        assert!(
            Emcy::decode(&Frame::new(0x081, &[]).unwrap())
                .unwrap()
                .is_reset()
        );
        assert_eq!(
            Emcy::decode(&Frame::new(0x086, &[0x30, 0x81]).unwrap())
                .unwrap()
                .name(),
            Some("heartbeat error")
        );
    }
}
