//! Content hashes for provenance (stimulus files, rig files, session inputs).

use sha2::{Digest, Sha256};

/// Lower-case hex SHA-256 (manifests, session provenance, image checks).
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
