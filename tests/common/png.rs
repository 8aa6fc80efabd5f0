//! The PNG check: signature and IHDR chunk of a written figure.
use std::path::Path;

/// Width and height from the IHDR chunk, after checking the PNG signature and
/// that IHDR is the first chunk, of length 13.
pub fn header(bytes: &[u8]) -> (u32, u32) {
    const SIG: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    assert!(bytes.len() > 33, "file too short for a PNG");
    assert_eq!(bytes[..8], SIG, "PNG signature");
    // first chunk: length (4) = 13, type (4) = IHDR, then width, height (BE)
    assert_eq!(u32::from_be_bytes(bytes[8..12].try_into().unwrap()), 13);
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

/// The bytes of the PNG at `path` (which must exist) and its [`header`] size.
pub fn read(path: &Path) -> (Vec<u8>, (u32, u32)) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let size = header(&bytes);
    (bytes, size)
}
