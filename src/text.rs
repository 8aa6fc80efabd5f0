//! Small text helpers shared by every layer: how numbers are written in
//! tables and files, and how quoted text is kept on one line in a message.
//! Depends on nothing else in the crate.

/// Shortest round-trip representation of a float.
pub fn fmt(x: f64) -> String {
    format!("{x:e}")
}

/// `text` with its control characters (a quoted newline, a carriage return)
/// escaped, so that a message quoting it stays on one line.
pub fn one_line(text: &str) -> String {
    text.chars().map(|c| if c.is_control() { c.escape_default().to_string() } else { c.to_string() }).collect()
}

/// A 64-bit FNV-1a digest of `bytes`, as 16 hex digits (file integrity, not security).
pub fn digest(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a(bytes.iter().copied()))
}

/// FNV-1a 64 of a byte stream: the one hash behind the project's digests
/// and design seeds.
pub fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

#[cfg(test)]
mod fnv_tests {
    use super::{digest, fnv1a};

    #[test]
    fn fnv1a_matches_the_published_test_vectors() {
        // The FNV reference vectors for 64-bit FNV-1a.
        assert_eq!(fnv1a([]), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(*b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(*b"foobar"), 0x8594_4171_f739_67e8);
        assert_eq!(digest(b"a"), "af63dc4c8601ec8c");
    }
}
