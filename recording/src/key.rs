//! The recording key: HMAC-SHA256 (RFC 2104) over the `sha2` crate, the key the recorder seals
//! segments with, and its key id (who sealed a file, without revealing the key).
//!
//! The key lives outside the recording directory (a systemd credential on the control PC, a
//! file in the stack's runtime directory under `exoctl up`): whoever can write the recordings
//! but not read the key cannot recompute a keyed chain, so they cannot cut, edit or re-seal a
//! file without `exoctl verify --key` noticing.

use std::path::Path;

use sha2::{Digest, Sha256};

/// SHA-256's block size, bytes (the HMAC pad length).
const BLOCK: usize = 64;

/// Shortest key accepted, bytes: RFC 2104 advises against keys shorter than the hash output.
pub const MIN_KEY_BYTES: usize = 32;

/// Length of a key as `exoctl up` and `deploy/install.sh` generate it, bytes.
pub const GENERATED_KEY_BYTES: usize = 32;

/// Domain tag of the key id, so that the id is no other use of SHA-256 over the key.
const KEY_ID_TAG: &[u8] = b"exo-recording-key-id-v1\0";

/// HMAC-SHA256, fed incrementally.
#[derive(Clone)]
pub struct HmacSha256 {
    inner: Sha256,
    /// The key XOR opad, for the outer hash.
    outer_pad: [u8; BLOCK],
}

impl std::fmt::Debug for HmacSha256 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The pads are the key: never printed.
        f.debug_struct("HmacSha256").finish_non_exhaustive()
    }
}

impl HmacSha256 {
    /// A MAC keyed with `key` (any length: a key longer than a block is hashed first).
    pub fn new(key: &[u8]) -> HmacSha256 {
        let mut block = [0u8; BLOCK];
        if key.len() > BLOCK {
            block[..32].copy_from_slice(&Sha256::digest(key));
        } else {
            block[..key.len()].copy_from_slice(key);
        }
        let mut inner_pad = [0u8; BLOCK];
        let mut outer_pad = [0u8; BLOCK];
        for i in 0..BLOCK {
            inner_pad[i] = block[i] ^ 0x36;
            outer_pad[i] = block[i] ^ 0x5c;
        }
        let mut inner = Sha256::new();
        inner.update(inner_pad);
        HmacSha256 { inner, outer_pad }
    }

    /// Feeds `bytes`.
    pub fn update(&mut self, bytes: impl AsRef<[u8]>) {
        self.inner.update(bytes);
    }

    /// The MAC.
    pub fn finalize(self) -> [u8; 32] {
        let inner = self.inner.finalize();
        let mut outer = Sha256::new();
        outer.update(self.outer_pad);
        outer.update(inner);
        outer.finalize().into()
    }
}

/// A key that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeyError {
    /// The key file cannot be read.
    Unreadable { path: String, error: String },
    /// The key is too short.
    TooShort { path: String, bytes: usize },
}

impl std::fmt::Display for KeyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Unreadable { path, error } => {
                write!(f, "recording key {path}: cannot be read: {error}")
            }
            Self::TooShort { path, bytes } => write!(
                f,
                "recording key {path}: {bytes} bytes, allowed: at least {MIN_KEY_BYTES} bytes \
                 (e.g. `head -c {GENERATED_KEY_BYTES} /dev/urandom > {path}`)"
            ),
        }
    }
}

impl std::error::Error for KeyError {}

/// The key segments are sealed with. Its bytes never appear in `Debug` output.
#[derive(Clone, PartialEq, Eq)]
pub struct RecordingKey {
    bytes: Vec<u8>,
    id: String,
}

impl std::fmt::Debug for RecordingKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingKey")
            .field("id", &self.id)
            .finish_non_exhaustive()
    }
}

impl RecordingKey {
    /// The key of `bytes` (the whole content of a key file, used as it is); `source` names it
    /// in the error.
    pub fn from_bytes(bytes: Vec<u8>, source: &str) -> Result<RecordingKey, KeyError> {
        if bytes.len() < MIN_KEY_BYTES {
            return Err(KeyError::TooShort {
                path: source.to_string(),
                bytes: bytes.len(),
            });
        }
        let mut h = Sha256::new();
        h.update(KEY_ID_TAG);
        h.update(&bytes);
        let id = crate::hex(&h.finalize()[..8]);
        Ok(RecordingKey { bytes, id })
    }

    /// Reads the key file at `path`.
    pub fn load(path: &Path) -> Result<RecordingKey, KeyError> {
        let bytes = std::fs::read(path).map_err(|e| KeyError::Unreadable {
            path: path.display().to_string(),
            error: e.to_string(),
        })?;
        Self::from_bytes(bytes, &path.display().to_string())
    }

    /// The key id: the first 8 bytes of a tagged SHA-256 of the key, hex. It is stored in the
    /// session metadata (who sealed the file) and tells which key a file needs; it does not
    /// let anyone compute the key.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// A MAC keyed with this key.
    pub fn mac(&self) -> HmacSha256 {
        HmacSha256::new(&self.bytes)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    fn hmac(key: &[u8], data: &[u8]) -> String {
        let mut m = HmacSha256::new(key);
        m.update(data);
        crate::hex(&m.finalize())
    }

    /// RFC 4231, section 4: test cases 1-4, 6 and 7 (HMAC-SHA-256), and 5 (truncated to 128 bits).
    #[test]
    fn hmac_sha256_matches_the_rfc_4231_test_vectors() {
        assert_eq!(
            hmac(&[0x0b; 20], b"Hi There"),
            "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"
        );
        assert_eq!(
            hmac(b"Jefe", b"what do ya want for nothing?"),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
        assert_eq!(
            hmac(&[0xaa; 20], &[0xdd; 50]),
            "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe"
        );
        let key4: Vec<u8> = (0x01..=0x19).collect();
        assert_eq!(
            hmac(&key4, &[0xcd; 50]),
            "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b"
        );
        assert_eq!(
            &hmac(&[0x0c; 20], b"Test With Truncation")[..32],
            "a3b6167473100ee06e0c796c2955552b"
        );
        assert_eq!(
            hmac(
                &[0xaa; 131],
                b"Test Using Larger Than Block-Size Key - Hash Key First"
            ),
            "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"
        );
        assert_eq!(
            hmac(
                &[0xaa; 131],
                b"This is a test using a larger than block-size key and a larger than \
                  block-size data. The key needs to be hashed before being used by the HMAC \
                  algorithm."
            ),
            "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2"
        );
    }

    #[test]
    fn fed_in_pieces_is_the_same_mac() {
        let mut m = HmacSha256::new(b"Jefe");
        m.update(b"what do ya ");
        m.update(b"want for nothing?");
        assert_eq!(
            crate::hex(&m.finalize()),
            hmac(b"Jefe", b"what do ya want for nothing?")
        );
    }

    #[test]
    fn a_short_key_is_refused_and_the_id_names_the_key_not_its_bytes() {
        let e = RecordingKey::from_bytes(vec![1; 31], "/run/k").unwrap_err();
        assert_eq!(
            e,
            KeyError::TooShort {
                path: "/run/k".into(),
                bytes: 31
            }
        );
        assert!(e.to_string().contains("at least 32 bytes"), "{e}");
        let a = RecordingKey::from_bytes(vec![1; 32], "a").unwrap();
        let b = RecordingKey::from_bytes(vec![2; 32], "b").unwrap();
        assert_eq!(a.id().len(), 16);
        assert_ne!(a.id(), b.id());
        assert!(!format!("{a:?}").contains("1, 1"), "{a:?}");
        let missing = RecordingKey::load(Path::new("/nonexistent/key")).unwrap_err();
        assert!(
            missing.to_string().contains("/nonexistent/key"),
            "{missing}"
        );
    }
}
