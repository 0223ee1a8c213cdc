//! The CTRP v2 message authentication key: HMAC-SHA-256 (RustCrypto `hmac` + `sha2`) with a key id.
//!
//! Key file format: a text file holding the secret as hexadecimal digits (16 to 64 bytes, i.e. 32 to 128
//! digits, upper or lower case); whitespace (spaces, line breaks) between digits is ignored and lines whose
//! first non-blank character is `#` are comments. The key id is not in the file: it is configured beside
//! the file name (`key_id`), so that a new key can be rolled out under a new id. Example:
//!
//! ```text
//! # CTRP v2 key of the robot PC, id 1
//! 00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff
//! ```

use crate::error::CtrpError;
use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::fmt;
use std::path::Path;

/// Length of the HMAC-SHA-256 tag in bytes.
pub const TAG_LEN: usize = 32;
/// Shortest accepted secret in bytes.
pub const KEY_MIN_LEN: usize = 16;
/// Longest accepted secret in bytes (the SHA-256 block size).
pub const KEY_MAX_LEN: usize = 64;

/// A CTRP v2 authentication key: its id and a keyed HMAC-SHA-256 state, prepared once so that tagging and
/// verifying a datagram never allocate. `Debug` does not show the secret.
#[derive(Clone)]
pub struct TipKey {
    id: u32,
    mac: Hmac<Sha256>,
}

impl fmt::Debug for TipKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TipKey")
            .field("id", &self.id)
            .finish_non_exhaustive()
    }
}

fn key_error(field: &str, value: String, constraint: &'static str) -> CtrpError {
    CtrpError::InvalidConfig {
        field: field.to_owned(),
        value,
        constraint,
    }
}

impl TipKey {
    /// A key with id `id` from the raw secret.
    ///
    /// # Errors
    /// A secret shorter than [`KEY_MIN_LEN`] or longer than [`KEY_MAX_LEN`] bytes.
    pub fn new(id: u32, secret: &[u8]) -> Result<TipKey, CtrpError> {
        if !(KEY_MIN_LEN..=KEY_MAX_LEN).contains(&secret.len()) {
            return Err(key_error(
                "key",
                format!("{} bytes", secret.len()),
                "16 to 64 bytes (32 to 128 hex digits)",
            ));
        }
        let mac = Hmac::<Sha256>::new_from_slice(secret)
            .map_err(|_| key_error("key", "rejected".into(), "a valid HMAC key"))?;
        Ok(TipKey { id, mac })
    }

    /// A key from the text of a key file (see the module docs for the format).
    ///
    /// # Errors
    /// A character that is not a hex digit (the line is named), an odd number of digits, a wrong length.
    pub fn from_hex(id: u32, text: &str) -> Result<TipKey, CtrpError> {
        let mut digits = String::new();
        for (i, line) in text.lines().enumerate() {
            let l = line.trim();
            if l.starts_with('#') {
                continue;
            }
            for c in l.chars().filter(|c| !c.is_whitespace()) {
                if !c.is_ascii_hexdigit() {
                    return Err(key_error(
                        "key",
                        format!("{c:?} on line {}", i + 1),
                        "hexadecimal digits (0-9, a-f), whitespace and # comment lines only",
                    ));
                }
                digits.push(c);
            }
        }
        let secret = hex::decode(&digits).map_err(|_| {
            key_error(
                "key",
                format!("{} hex digits", digits.len()),
                "an even number of hex digits",
            )
        })?;
        TipKey::new(id, &secret)
    }

    /// Reads a key file (see the module docs for the format).
    ///
    /// # Errors
    /// The file cannot be read or is not a valid key; the error names the file.
    pub fn from_file(id: u32, path: &Path) -> Result<TipKey, CtrpError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            key_error(
                "key_file",
                format!("{}: {e}", path.display()),
                "a readable key file",
            )
        })?;
        TipKey::from_hex(id, &text).map_err(|e| match e {
            CtrpError::InvalidConfig {
                value, constraint, ..
            } => key_error(
                "key_file",
                format!("{}: {value}", path.display()),
                constraint,
            ),
            other => other,
        })
    }

    /// The key id (sent in every v2 datagram).
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The HMAC-SHA-256 tag of `data`. Never allocates.
    pub fn tag(&self, data: &[u8]) -> [u8; TAG_LEN] {
        let mut m = self.mac.clone();
        m.update(data);
        m.finalize().into_bytes().into()
    }

    /// Checks `tag` against the tag of `data` in constant time. Never allocates.
    pub fn verify(&self, data: &[u8], tag: &[u8]) -> bool {
        let mut m = self.mac.clone();
        m.update(data);
        m.verify_slice(tag).is_ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_file_text_is_parsed_and_checked() {
        let k = TipKey::from_hex(
            7,
            "# comment\n 0011 2233 4455 6677\n8899aabbccddeeff\n# end\n",
        )
        .unwrap();
        assert_eq!(k.id(), 7);
        assert!(!format!("{k:?}").contains("0011"));
        let e = TipKey::from_hex(1, "00112233445566778899aabbccddeefx").unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
        assert!(TipKey::from_hex(1, "001").is_err());
        assert!(TipKey::from_hex(1, "0011").is_err()); // too short
        assert!(TipKey::from_hex(1, &"ab".repeat(65)).is_err()); // too long
        let t = k.tag(b"abc");
        assert!(k.verify(b"abc", &t));
        assert!(!k.verify(b"abd", &t));
        assert!(!k.verify(b"abc", &t[..31]));
    }
}
