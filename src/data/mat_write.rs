//! A minimal level-5 MAT writer: real double column vectors, uncompressed
//! (what MATLAB's `save -v6` writes). The `matfile` crate reads MAT files but
//! cannot write them; this is enough for `learn --out F.mat` (`f`, `f_std`, `r`).

/// The bytes of a MAT file holding each `(name, values)` as an `N x 1` double.
///
/// Names must be valid MATLAB identifiers (the callers use fixed ones).
pub fn column_vectors(vars: &[(&str, &[f64])]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(format!("{:<116}", "MATLAB 5.0 MAT-file, Platform: kilc, Created by: kilc-tune").as_bytes());
    out.extend_from_slice(&[0u8; 8]); // no subsystem data
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    for (name, values) in vars {
        let mut body = Vec::new();
        sub(&mut body, 6, &[6u32.to_le_bytes(), 0u32.to_le_bytes()].concat()); // flags: class double
        let dims = [(values.len() as i32).to_le_bytes(), 1i32.to_le_bytes()].concat();
        sub(&mut body, 5, &dims);
        sub(&mut body, 1, name.as_bytes());
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        sub(&mut body, 9, &data);
        sub(&mut out, 14, &body);
    }
    out
}

/// Append a long-format element (type, byte count, data padded to 8 bytes).
fn sub(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
    out.resize(out.len() + (8 - data.len() % 8) % 8, 0);
}

#[cfg(test)]
mod tests {
    #[test]
    fn written_vectors_read_back_through_the_crate() {
        let f = [1.5, -2.25e-7, 0.1, f64::MIN_POSITIVE];
        let s = [0.0, 1.0, 2.0, 3.0];
        let bytes = super::column_vectors(&[("f", &f), ("f_std", &s)]);
        let file = matfile::MatFile::parse(bytes.as_slice()).unwrap();
        for (name, want) in [("f", &f), ("f_std", &s)] {
            let a = file.find_by_name(name).unwrap();
            assert_eq!(a.size(), &vec![4, 1]);
            match a.data() {
                matfile::NumericData::Double { real, imag: None } => assert_eq!(real.as_slice(), want.as_slice()),
                other => panic!("{other:?}"),
            }
        }
        // And through kilc's own scanner.
        let cat = crate::data::mat::scan(&bytes, "x.mat").unwrap();
        let m = cat.matrix(cat.get("f").unwrap(), "x.mat").unwrap();
        assert_eq!((m.rows, m.cols, m.data.as_slice()), (4, 1, f.as_slice()));
    }
}
