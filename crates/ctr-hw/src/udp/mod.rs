//! UDP tip positions: the "CTRP" v1 datagram, a validating receiver with a newest-sample slot, a sender and a
//! CSV replay.
//!
//! Datagram (little-endian, fixed 80 bytes): magic `CTRP`, version 1, flags (bit0 covariance present, bit1
//! tracking valid, bit2 UNIX-time domain), marker id u16, session id u32, sequence u32, capture time u64 ns,
//! x y z f64 metres (tracker frame), quality f32 metres (NaN = unknown), covariance upper triangle 6 x f32 m^2,
//! CRC-32 (IEEE) over bytes 0..76.

pub mod receiver;
pub mod sender;

pub use receiver::{
    RejectCounters, TipEvent, TipFilter, TipReceiver, TipReceiverConfig, TipSample, TipSlot,
};
pub use sender::{ReplayOptions, ReplayReport, TipSender, replay_csv};

use std::fmt;

/// Datagram length of version 1.
pub const CTRP_V1_LEN: usize = 80;
/// Magic bytes.
pub const CTRP_MAGIC: [u8; 4] = *b"CTRP";
/// Flag: covariance present.
pub const FLAG_COVARIANCE: u8 = 0x01;
/// Flag: tracking valid (0 = marker lost, position ignored).
pub const FLAG_TRACKING_VALID: u8 = 0x02;
/// Flag: capture time is UNIX time (else sender monotonic).
pub const FLAG_UNIX_TIME: u8 = 0x04;
const FLAG_RESERVED: u8 = !0x07;

/// One decoded tip datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipDatagram {
    /// Flags (see `FLAG_*`).
    pub flags: u8,
    /// Marker / tool id.
    pub marker_id: u16,
    /// Session id (random at sender start).
    pub session_id: u32,
    /// Sequence number (+1 per frame, wraps).
    pub sequence: u32,
    /// Capture time (mid-exposure) in ns.
    pub capture_time_ns: u64,
    /// Position in metres, tracker frame.
    pub position_m: [f64; 3],
    /// RMS residual in metres (NaN = unknown).
    pub quality_m: f32,
    /// Covariance upper triangle xx, xy, xz, yy, yz, zz in m^2.
    pub covariance_m2: [f32; 6],
}

/// Why a datagram was rejected (each reason has its own counter).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum RejectReason {
    /// Source address not in the allow-list.
    Source,
    /// Wrong length for the version.
    Size,
    /// Wrong magic.
    Magic,
    /// Unknown version.
    Version,
    /// Reserved flag bits set.
    ReservedFlags,
    /// CRC mismatch.
    Crc,
    /// A position or covariance value is not finite (or quality is infinite).
    NonFinite,
    /// Covariance not positive semi-definite-like (negative diagonal or |off-diagonal| too large).
    Covariance,
    /// Duplicate or reordered sequence number.
    Sequence,
    /// Latency above the limit.
    Stale,
    /// Outside the workspace bounds.
    Workspace,
    /// Jump faster than the speed gate.
    SpeedGate,
}

impl RejectReason {
    /// All reasons, in validation order.
    pub const ALL: [RejectReason; 12] = [
        RejectReason::Source,
        RejectReason::Size,
        RejectReason::Magic,
        RejectReason::Version,
        RejectReason::ReservedFlags,
        RejectReason::Crc,
        RejectReason::NonFinite,
        RejectReason::Covariance,
        RejectReason::Sequence,
        RejectReason::Stale,
        RejectReason::Workspace,
        RejectReason::SpeedGate,
    ];
    /// Index into counter arrays.
    pub fn index(self) -> usize {
        Self::ALL.iter().position(|r| *r == self).unwrap_or(0)
    }
}

impl fmt::Display for RejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self, f)
    }
}

impl TipDatagram {
    /// True when bit1 (tracking valid) is set.
    pub fn tracking_valid(&self) -> bool {
        self.flags & FLAG_TRACKING_VALID != 0
    }

    /// Encodes to the 80-byte wire format (CRC computed). Never allocates.
    pub fn encode(&self) -> [u8; CTRP_V1_LEN] {
        let mut b = [0u8; CTRP_V1_LEN];
        b[0..4].copy_from_slice(&CTRP_MAGIC);
        b[4] = 1;
        b[5] = self.flags;
        b[6..8].copy_from_slice(&self.marker_id.to_le_bytes());
        b[8..12].copy_from_slice(&self.session_id.to_le_bytes());
        b[12..16].copy_from_slice(&self.sequence.to_le_bytes());
        b[16..24].copy_from_slice(&self.capture_time_ns.to_le_bytes());
        for (i, v) in self.position_m.iter().enumerate() {
            b[24 + 8 * i..32 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        b[48..52].copy_from_slice(&self.quality_m.to_le_bytes());
        for (i, v) in self.covariance_m2.iter().enumerate() {
            b[52 + 4 * i..56 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        let crc = crc32fast::hash(&b[..76]);
        b[76..80].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// Decodes and checks the wire format in order: size, magic, version, reserved flags, CRC. Value checks
    /// (finite, covariance) are done by [`TipDatagram::check_values`]. Never panics, never allocates.
    pub fn decode(buf: &[u8]) -> Result<Self, RejectReason> {
        if buf.len() < 5 {
            return Err(RejectReason::Size);
        }
        if buf[0..4] != CTRP_MAGIC {
            return Err(RejectReason::Magic);
        }
        if buf[4] != 1 {
            return Err(RejectReason::Version);
        }
        if buf.len() != CTRP_V1_LEN {
            return Err(RejectReason::Size);
        }
        if buf[5] & FLAG_RESERVED != 0 {
            return Err(RejectReason::ReservedFlags);
        }
        let crc = u32::from_le_bytes([buf[76], buf[77], buf[78], buf[79]]);
        if crc32fast::hash(&buf[..76]) != crc {
            return Err(RejectReason::Crc);
        }
        let u32_at = |o: usize| u32::from_le_bytes([buf[o], buf[o + 1], buf[o + 2], buf[o + 3]]);
        let f64_at = |o: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&buf[o..o + 8]);
            f64::from_le_bytes(a)
        };
        let f32_at = |o: usize| f32::from_bits(u32_at(o));
        let mut t = [0u8; 8];
        t.copy_from_slice(&buf[16..24]);
        Ok(TipDatagram {
            flags: buf[5],
            marker_id: u16::from_le_bytes([buf[6], buf[7]]),
            session_id: u32_at(8),
            sequence: u32_at(12),
            capture_time_ns: u64::from_le_bytes(t),
            position_m: [f64_at(24), f64_at(32), f64_at(40)],
            quality_m: f32_at(48),
            covariance_m2: [
                f32_at(52),
                f32_at(56),
                f32_at(60),
                f32_at(64),
                f32_at(68),
                f32_at(72),
            ],
        })
    }

    /// Value checks of a tracking-valid sample: finite position and covariance, quality finite or NaN, and (if
    /// present) covariance diagonal >= 0 with |off-diagonal| <= sqrt(ii * jj).
    pub fn check_values(&self) -> Result<(), RejectReason> {
        if self.position_m.iter().any(|v| !v.is_finite())
            || self.quality_m.is_infinite()
            || self.covariance_m2.iter().any(|v| !v.is_finite())
        {
            return Err(RejectReason::NonFinite);
        }
        if self.flags & FLAG_COVARIANCE != 0 {
            let [xx, xy, xz, yy, yz, zz] = self.covariance_m2.map(f64::from);
            if xx < 0.0 || yy < 0.0 || zz < 0.0 {
                return Err(RejectReason::Covariance);
            }
            let tol = 1.0 + 1e-6;
            if xy.abs() > (xx * yy).sqrt() * tol
                || xz.abs() > (xx * zz).sqrt() * tol
                || yz.abs() > (yy * zz).sqrt() * tol
            {
                return Err(RejectReason::Covariance);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> TipDatagram {
        TipDatagram {
            flags: FLAG_COVARIANCE | FLAG_TRACKING_VALID,
            marker_id: 7,
            session_id: 0xDEAD_BEEF,
            sequence: 42,
            capture_time_ns: 1_500_000_000,
            position_m: [0.01, -0.02, 0.15],
            quality_m: 0.0002,
            covariance_m2: [1e-6, 0.0, 0.0, 1e-6, 0.0, 4e-6],
        }
    }

    /// Produced independently with Python `struct.pack('<4sBBHIIQdddf6f', ...)` + `zlib.crc32`.
    const GOLDEN: &str = "4354525001030700efbeadde2a000000002f6859000000007b14ae47e17a843f7b14ae47e17a94bf333333333333c33f17b75139bd3786350000000000000000bd37863500000000bd3786361f6fb66b";

    fn hex(b: &[u8]) -> String {
        b.iter().map(|x| format!("{x:02x}")).collect()
    }

    #[test]
    fn golden_vector() {
        let b = sample().encode();
        assert_eq!(hex(&b), GOLDEN);
        assert_eq!(TipDatagram::decode(&b).unwrap(), sample());
    }

    #[test]
    fn ordered_wire_checks() {
        let good = sample().encode();
        assert_eq!(TipDatagram::decode(&good[..79]), Err(RejectReason::Size));
        assert_eq!(TipDatagram::decode(&[]), Err(RejectReason::Size));
        let mut b = good;
        b[0] = b'X';
        assert_eq!(TipDatagram::decode(&b), Err(RejectReason::Magic));
        let mut b = good;
        b[4] = 2;
        assert_eq!(TipDatagram::decode(&b), Err(RejectReason::Version));
        let mut b = good;
        b[5] |= 0x80;
        assert_eq!(TipDatagram::decode(&b), Err(RejectReason::ReservedFlags));
        let mut b = good;
        b[30] ^= 1;
        assert_eq!(TipDatagram::decode(&b), Err(RejectReason::Crc));
        let mut long = [0u8; 81];
        long[..80].copy_from_slice(&good);
        assert_eq!(TipDatagram::decode(&long), Err(RejectReason::Size));
    }

    #[test]
    fn value_checks() {
        let mut s = sample();
        s.check_values().unwrap();
        s.quality_m = f32::NAN;
        s.check_values().unwrap();
        s.position_m[1] = f64::NAN;
        assert_eq!(s.check_values(), Err(RejectReason::NonFinite));
        let mut s = sample();
        s.covariance_m2[0] = -1e-6;
        assert_eq!(s.check_values(), Err(RejectReason::Covariance));
        let mut s = sample();
        s.covariance_m2[1] = 2e-6;
        assert_eq!(s.check_values(), Err(RejectReason::Covariance));
    }
}
