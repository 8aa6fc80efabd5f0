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
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}
