//! The simulated drive's object dictionary: typed entries with access rights and value ranges.

use crate::canopen::sdo::{
    ABORT_LENGTH_HIGH, ABORT_NO_OBJECT, ABORT_NO_SUB, ABORT_READ_ONLY, ABORT_TOO_HIGH,
    ABORT_TOO_LOW, ABORT_TYPE_LENGTH, ABORT_WRITE_ONLY,
};

/// CANopen data types used by the EPOS4 subset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// UNSIGNED8.
    U8,
    /// INTEGER8.
    I8,
    /// UNSIGNED16.
    U16,
    /// INTEGER16.
    I16,
    /// UNSIGNED32.
    U32,
    /// INTEGER32.
    I32,
    /// UNSIGNED64 (stored as bytes).
    U64,
    /// VISIBLE_STRING.
    Str,
    /// DOMAIN.
    Domain,
}

impl DataType {
    /// Size in bytes of numeric types; `None` for strings and domains.
    pub fn size(self) -> Option<usize> {
        Some(match self {
            DataType::U8 | DataType::I8 => 1,
            DataType::U16 | DataType::I16 => 2,
            DataType::U32 | DataType::I32 => 4,
            DataType::U64 => 8,
            DataType::Str | DataType::Domain => return None,
        })
    }
    fn signed(self) -> bool {
        matches!(self, DataType::I8 | DataType::I16 | DataType::I32)
    }
    fn is_bytes(self) -> bool {
        matches!(self, DataType::U64 | DataType::Str | DataType::Domain)
    }
}

/// Access rights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read only (may change internally).
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
    /// Constant.
    Const,
}

/// One object dictionary entry.
#[derive(Debug, Clone)]
pub struct Entry {
    /// Index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Data type.
    pub ty: DataType,
    /// Access.
    pub access: Access,
    /// PDO-mappable.
    pub pdo: bool,
    /// Minimum value (numeric types).
    pub min: i64,
    /// Maximum value (numeric types; maximum length for byte types).
    pub max: i64,
    /// Default value.
    pub default: i64,
    /// Current value (numeric types).
    pub value: i64,
    /// Current bytes (U64, strings, domains).
    pub bytes: Vec<u8>,
    default_bytes: Vec<u8>,
}

/// A sorted object dictionary with binary-search lookup (no allocation on numeric access).
#[derive(Debug, Clone, Default)]
pub struct ObjectDictionary {
    entries: Vec<Entry>,
}

fn type_range(ty: DataType) -> (i64, i64) {
    match ty {
        DataType::U8 => (0, 0xFF),
        DataType::I8 => (-128, 127),
        DataType::U16 => (0, 0xFFFF),
        DataType::I16 => (-32768, 32767),
        DataType::U32 => (0, 0xFFFF_FFFF),
        DataType::I32 => (i64::from(i32::MIN), i64::from(i32::MAX)),
        _ => (0, 4096),
    }
}

impl ObjectDictionary {
    /// Adds a numeric entry with the full range of its type.
    pub fn add(
        &mut self,
        index: u16,
        sub: u8,
        ty: DataType,
        access: Access,
        pdo: bool,
        default: i64,
    ) {
        let (min, max) = type_range(ty);
        self.add_range(index, sub, ty, access, pdo, default, min, max);
    }

    /// Adds a numeric entry with a value range.
    #[allow(clippy::too_many_arguments)]
    pub fn add_range(
        &mut self,
        index: u16,
        sub: u8,
        ty: DataType,
        access: Access,
        pdo: bool,
        default: i64,
        min: i64,
        max: i64,
    ) {
        self.insert(Entry {
            index,
            sub,
            ty,
            access,
            pdo,
            min,
            max,
            default,
            value: default,
            bytes: Vec::new(),
            default_bytes: Vec::new(),
        });
    }

    /// Adds a byte-valued entry (U64, string, domain) with a maximum length.
    pub fn add_bytes(
        &mut self,
        index: u16,
        sub: u8,
        ty: DataType,
        access: Access,
        default: &[u8],
        max_len: usize,
    ) {
        self.insert(Entry {
            index,
            sub,
            ty,
            access,
            pdo: false,
            min: 0,
            max: max_len as i64,
            default: 0,
            value: 0,
            bytes: default.to_vec(),
            default_bytes: default.to_vec(),
        });
    }

    fn insert(&mut self, e: Entry) {
        match self.pos(e.index, e.sub) {
            Ok(i) => self.entries[i] = e,
            Err(i) => self.entries.insert(i, e),
        }
    }

    fn pos(&self, index: u16, sub: u8) -> Result<usize, usize> {
        self.entries
            .binary_search_by(|e| (e.index, e.sub).cmp(&(index, sub)))
    }

    /// The entry at `index:sub`.
    pub fn get(&self, index: u16, sub: u8) -> Option<&Entry> {
        self.pos(index, sub).ok().map(|i| &self.entries[i])
    }

    /// All entries, sorted.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// True when any sub-index of `index` exists.
    pub fn has_index(&self, index: u16) -> bool {
        let i = self.pos(index, 0).unwrap_or_else(|i| i);
        self.entries.get(i).is_some_and(|e| e.index == index)
    }

    /// Numeric value (0 when missing).
    pub fn value(&self, index: u16, sub: u8) -> i64 {
        self.get(index, sub).map_or(0, |e| e.value)
    }

    /// Sets a numeric value internally (bypasses access rights; clamps to the type). No allocation.
    pub fn set(&mut self, index: u16, sub: u8, v: i64) {
        if let Ok(i) = self.pos(index, sub) {
            let (lo, hi) = type_range(self.entries[i].ty);
            self.entries[i].value = v.clamp(lo, hi);
        }
    }

    /// Restores defaults of all entries whose index is in `range`.
    pub fn reset_range(&mut self, range: std::ops::RangeInclusive<u16>) {
        for e in &mut self.entries {
            if range.contains(&e.index) {
                e.value = e.default;
                e.bytes.clone_from(&e.default_bytes);
            }
        }
    }

    /// Access check and lookup for an SDO read; returns the entry or the abort code.
    pub fn check_read(&self, index: u16, sub: u8) -> Result<&Entry, u32> {
        let e = self.lookup(index, sub)?;
        if e.access == Access::Wo {
            return Err(ABORT_WRITE_ONLY);
        }
        Ok(e)
    }

    fn lookup(&self, index: u16, sub: u8) -> Result<&Entry, u32> {
        match self.get(index, sub) {
            Some(e) => Ok(e),
            None if self.has_index(index) => Err(ABORT_NO_SUB),
            None => Err(ABORT_NO_OBJECT),
        }
    }

    /// Serialises an entry's value little-endian into `out` (cleared first).
    pub fn read_into(&self, index: u16, sub: u8, out: &mut Vec<u8>) -> Result<(), u32> {
        let e = self.check_read(index, sub)?;
        out.clear();
        if e.ty.is_bytes() {
            out.extend_from_slice(&e.bytes);
        } else {
            let n = e.ty.size().unwrap_or(4);
            out.extend_from_slice(&e.value.to_le_bytes()[..n]);
        }
        Ok(())
    }

    /// Decodes `data` for an SDO write to `index:sub` with access, length and range checks; returns the numeric
    /// value (0 for byte types). Does not store.
    pub fn check_write(&self, index: u16, sub: u8, data: &[u8]) -> Result<i64, u32> {
        let e = self.lookup(index, sub)?;
        if matches!(e.access, Access::Ro | Access::Const) {
            return Err(ABORT_READ_ONLY);
        }
        if e.ty.is_bytes() {
            if let Some(n) = e.ty.size()
                && data.len() != n
            {
                return Err(ABORT_TYPE_LENGTH);
            }
            if data.len() as i64 > e.max {
                return Err(ABORT_LENGTH_HIGH);
            }
            return Ok(0);
        }
        let n = e.ty.size().unwrap_or(4);
        if data.len() != n {
            return Err(ABORT_TYPE_LENGTH);
        }
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(data);
        let raw = u64::from_le_bytes(b);
        let v = if e.ty.signed() {
            let shift = 64 - 8 * n as u32;
            ((raw << shift) as i64) >> shift
        } else {
            raw as i64
        };
        if v < e.min {
            return Err(ABORT_TOO_LOW);
        }
        if v > e.max {
            return Err(ABORT_TOO_HIGH);
        }
        Ok(v)
    }

    /// Stores a checked write (numeric value or bytes).
    pub fn store(&mut self, index: u16, sub: u8, value: i64, data: &[u8]) {
        if let Ok(i) = self.pos(index, sub) {
            let e = &mut self.entries[i];
            if e.ty.is_bytes() {
                e.bytes.clear();
                e.bytes.extend_from_slice(data);
            } else {
                e.value = value;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checks_access_length_range() {
        let mut od = ObjectDictionary::default();
        od.add(0x1017, 0, DataType::U16, Access::Rw, false, 0);
        od.add(0x6041, 0, DataType::U16, Access::Ro, true, 0);
        od.add_range(
            0x6083,
            0,
            DataType::U32,
            Access::Rw,
            true,
            10000,
            1,
            0xFFFF_FFFF,
        );
        od.add(0x607D, 1, DataType::I32, Access::Rw, false, 0);
        od.add_bytes(0x1008, 0, DataType::Str, Access::Const, b"EPOS4", 64);
        assert_eq!(
            od.check_write(0x1017, 0, &[100, 0, 0, 0]),
            Err(ABORT_TYPE_LENGTH)
        );
        assert_eq!(od.check_write(0x1017, 0, &[100, 0]), Ok(100));
        assert_eq!(od.check_write(0x6041, 0, &[1, 0]), Err(ABORT_READ_ONLY));
        assert_eq!(od.check_write(0x6083, 0, &[0, 0, 0, 0]), Err(ABORT_TOO_LOW));
        assert_eq!(od.check_write(0x607D, 1, &(-5i32).to_le_bytes()), Ok(-5));
        assert_eq!(od.check_write(0x607D, 3, &[0; 4]), Err(ABORT_NO_SUB));
        assert_eq!(od.check_write(0x2222, 0, &[0; 4]), Err(ABORT_NO_OBJECT));
        let mut out = Vec::new();
        od.read_into(0x1008, 0, &mut out).unwrap();
        assert_eq!(out, b"EPOS4");
        od.set(0x6041, 0, 0x237);
        od.read_into(0x6041, 0, &mut out).unwrap();
        assert_eq!(out, [0x37, 0x02]);
    }
}
