//! Level-5 MAT files (MATLAB's `save` default `-v7`, compressed, and `-v6`,
//! uncompressed), read with the `matfile` crate.
//!
//! The crate decodes numeric arrays but silently drops every other variable
//! (struct, cell, object, char, sparse) and fails the whole file on some that
//! it does not know (MATLAB's `string`, `table` and `datetime` objects). So a
//! small scanner here walks the file's top-level elements first: it inflates
//! compressed ones, reads each variable's class, flags, size and name, and
//! detects truncated or corrupt files and v7.3 (HDF5) files. Only the
//! variables kilc needs, already checked to be real double or single
//! matrices, are then handed to the crate (as uncompressed elements).
use super::columns::{ColumnMap, NAMES};
use super::{Log, Signal};
use crate::error::{KilcError, Result};

/// MAT element type of a matrix.
const MI_MATRIX: u32 = 14;
/// MAT element type of a zlib-compressed element.
const MI_COMPRESSED: u32 = 15;
/// The HDF5 signature (a v7.3 MAT file has it at byte 512).
const HDF5: &[u8; 8] = b"\x89HDF\r\n\x1a\n";

/// One top-level variable of a MAT file.
#[derive(Debug, Clone)]
pub struct Variable {
    /// Its name.
    pub name: String,
    /// MATLAB's class number (6 double, 7 single, 2 struct, ...).
    pub class: u8,
    /// Complex flag.
    pub complex: bool,
    /// Logical flag.
    pub logical: bool,
    /// Size (empty where the class does not store one, as for objects).
    pub dims: Vec<i64>,
    /// Where its top-level element starts in the file.
    at: usize,
    /// The element's byte count (after its 8-byte tag).
    len: usize,
    /// True for a zlib-compressed element (inflated only when the variable is read).
    compressed: bool,
}

impl Variable {
    /// What the variable is, in MATLAB's words (`double`, `a struct`, ...).
    pub fn class_name(&self) -> &'static str {
        if self.logical {
            return "logical";
        }
        match self.class {
            1 => "a cell array",
            2 => "a struct",
            3 => "an object",
            4 => "a char array",
            5 => "a sparse matrix",
            6 => "double",
            7 => "single",
            8 => "int8",
            9 => "uint8",
            10 => "int16",
            11 => "uint16",
            12 => "int32",
            13 => "uint32",
            14 => "int64",
            15 => "uint64",
            16 => "a function handle",
            17 => "an object (string, table, datetime, ...)",
            _ => "of an unknown class",
        }
    }

    fn size_text(&self) -> String {
        self.dims.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(" x ")
    }
}

/// The variables of a MAT file (the file's bytes are borrowed, not copied).
#[derive(Debug, Clone)]
pub struct Catalogue<'a> {
    /// The whole file.
    bytes: &'a [u8],
    /// The variables in file order.
    pub variables: Vec<Variable>,
}

/// Output bytes inflated to read a compressed variable's header (flags, size, name).
const HEAD_BYTES: usize = 4096;

/// A real 2-D numeric variable: `rows x cols`, column-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// The values, column after column.
    pub data: Vec<f64>,
}

struct Reader<'a> {
    buf: &'a [u8],
    little: bool,
}

impl Reader<'_> {
    fn u32(&self, at: usize) -> Option<u32> {
        let b: [u8; 4] = self.buf.get(at..at.checked_add(4)?)?.try_into().ok()?;
        Some(if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }

    fn i32(&self, at: usize) -> Option<i32> {
        self.u32(at).map(|v| v as i32)
    }

    /// A sub-element at `at`: (type, data bytes, offset of the next one); small or long format.
    fn sub(&self, at: usize) -> Option<(u32, &[u8], usize)> {
        let first = self.u32(at)?;
        if first >> 16 != 0 {
            let (ty, n) = (first & 0xffff, (first >> 16) as usize);
            (n <= 4).then_some(())?;
            Some((ty, self.buf.get(at + 4..at + 4 + n)?, at + 8))
        } else {
            let n = self.u32(at + 4)? as usize;
            let data = self.buf.get(at + 8..(at + 8).checked_add(n)?)?;
            Some((first, data, at + 8 + pad8(n)))
        }
    }
}

fn pad8(n: usize) -> usize {
    n.div_ceil(8) * 8
}

/// Class, flags, size and name of a matrix element's data (`data` after the element tag).
fn matrix_header(data: &[u8], little: bool) -> Option<(u8, bool, bool, Vec<i64>, String)> {
    let rd = Reader { buf: data, little };
    let (ty, flags, next) = rd.sub(0)?;
    (ty == 6 && flags.len() == 8).then_some(())?;
    let word = Reader { buf: flags, little }.u32(0)?;
    let (class, complex, logical) = ((word & 0xff) as u8, word & 0x800 != 0, word & 0x200 != 0);
    let (dims, next) = if class == 17 {
        (Vec::new(), next) // an opaque object: its name follows the flags
    } else {
        let (ty, d, after) = rd.sub(next)?;
        (ty == 5 && d.len() % 4 == 0).then_some(())?;
        let r = Reader { buf: d, little };
        ((0..d.len() / 4).map(|i| r.i32(4 * i).map(i64::from)).collect::<Option<Vec<_>>>()?, after)
    };
    let (ty, name, _) = rd.sub(next)?;
    (ty == 1 || ty == 16).then_some(())?;
    let name = String::from_utf8_lossy(name).trim_end_matches('\0').to_string();
    Some((class, complex, logical, dims, name))
}

/// Inflate a zlib stream (up to about `limit` output bytes when given); the
/// bytes it gave and, when the stream is corrupt or ends early, why.
fn inflate(data: &[u8], limit: Option<usize>) -> (Vec<u8>, Option<String>) {
    let mut d = flate2::Decompress::new(true);
    let guess = data.len().saturating_mul(4);
    let mut out = Vec::with_capacity(limit.map_or(guess, |l| l.min(guess)).max(256));
    loop {
        if limit.is_some_and(|l| out.len() >= l) {
            return (out, None);
        }
        if out.len() == out.capacity() {
            // Never more than `limit` (a zip bomb stops there).
            let room = limit.map_or(out.capacity(), |l| out.capacity().min(l.saturating_sub(out.len()).max(256)));
            out.reserve(room);
        }
        let (in_before, out_before) = (d.total_in(), d.total_out());
        let at = usize::try_from(in_before).unwrap_or(usize::MAX).min(data.len());
        match d.decompress_vec(&data[at..], &mut out, flate2::FlushDecompress::None) {
            Ok(flate2::Status::StreamEnd) => return (out, None),
            Ok(_) if d.total_in() == in_before && d.total_out() == out_before && out.len() < out.capacity() => {
                return (out, Some("the compressed data ends early".into()));
            }
            Ok(_) => {}
            Err(e) => return (out, Some(format!("the compressed data is corrupt ({e})"))),
        }
    }
}

fn is_v73(bytes: &[u8], version: u16) -> bool {
    version == 0x0200 || bytes.starts_with(HDF5) || bytes.get(512..520) == Some(HDF5.as_slice())
}

/// Walk the top-level elements of a MAT file; errors name `origin`.
pub fn scan<'a>(bytes: &'a [u8], origin: &str) -> Result<Catalogue<'a>> {
    let fail = |m: String| KilcError::input(origin, m);
    let v73 = "is a MATLAB v7.3 (HDF5) MAT file, which kilc cannot read: save it with save(..., '-v7') or export a CSV";
    if bytes.starts_with(HDF5) {
        return Err(fail(v73.into()));
    }
    if bytes.len() < 128 {
        return Err(fail(format!(
            "not a MAT file, or a truncated one: {} bytes, where a level-5 MAT file starts with a 128-byte header",
            bytes.len()
        )));
    }
    let little = match &bytes[126..128] {
        b"IM" => true,
        b"MI" => false,
        _ => {
            return Err(fail(
                "not a level-5 MAT file (no endian mark 'IM' at byte 126; MATLAB v4 or another format): save it with save(..., '-v7') or export a CSV".into(),
            ))
        }
    };
    let version = if little { u16::from_le_bytes([bytes[124], bytes[125]]) } else { u16::from_be_bytes([bytes[124], bytes[125]]) };
    if is_v73(bytes, version) {
        return Err(fail(v73.into()));
    }
    if version != 0x0100 {
        return Err(fail(format!("unknown MAT file version 0x{version:04x} (expected 0x0100, level 5)")));
    }
    let rd = Reader { buf: bytes, little };
    let mut variables: Vec<Variable> = Vec::new();
    let mut pos = 128usize;
    while pos < bytes.len() {
        let index = variables.len() + 1;
        let rest = &bytes[pos..];
        if rest.len() < 8 {
            if rest.iter().all(|&b| b == 0) {
                break; // trailing padding
            }
            return Err(fail(format!("truncated file: {} stray bytes at byte {pos} after variable {}", rest.len(), index - 1)));
        }
        let (ty, n) = match (rd.u32(pos), rd.u32(pos + 4)) {
            (Some(t), Some(n)) => (t, n as usize),
            _ => return Err(fail(format!("truncated file at byte {pos}"))),
        };
        let available = rest.len() - 8;
        let body = &rest[8..8 + n.min(available)];
        let (element, next, problem) = match ty {
            MI_MATRIX => (std::borrow::Cow::Borrowed(&rest[..8 + n.min(available)]), pos + 8 + pad8(n), None),
            MI_COMPRESSED => {
                let (out, err) = inflate(body, Some(HEAD_BYTES));
                (std::borrow::Cow::Owned(out), pos + 8 + n, err)
            }
            _ => return Err(fail(format!("not a valid MAT file: unexpected element type {ty} at byte {pos} (variable {index})"))),
        };
        let er = Reader { buf: &element, little };
        let inner = er.u32(0).zip(er.u32(4)).filter(|(t, _)| *t == MI_MATRIX);
        let header = inner.and_then(|(_, m)| {
            let data = element.get(8..)?;
            matrix_header(&data[..(m as usize).min(data.len())], little)
        });
        let what = match &header {
            Some((.., name)) if !name.is_empty() => format!("variable '{}' (element {index} at byte {pos})", crate::text::one_line(name)),
            _ => format!("element {index} at byte {pos}"),
        };
        if n > available {
            return Err(fail(format!("truncated file: it ends inside {what}, after {available} of its {n} bytes; save it again")));
        }
        if let Some(p) = problem {
            return Err(fail(format!("{what}: {p}; the file is damaged, save it again")));
        }
        // The size of a compressed element is checked when it is read in full.
        let complete = ty == MI_COMPRESSED || inner.is_some_and(|(_, m)| element.len() >= 8 + m as usize);
        // An element whose header kilc cannot read (a kind it does not know, or
        // damage that left the sizes intact) is kept without a name: it only
        // matters when a wanted variable is then missing.
        let (class, complex, logical, dims, name) = header.filter(|_| complete).unwrap_or((0, false, false, Vec::new(), String::new()));
        if !name.is_empty() && variables.iter().any(|v| v.name == name) {
            return Err(fail(format!("variable '{}' appears twice", crate::text::one_line(&name))));
        }
        variables.push(Variable { name, class, complex, logical, dims, at: pos, len: n, compressed: ty == MI_COMPRESSED });
        pos = next;
    }
    Ok(Catalogue { bytes, variables })
}

impl Catalogue<'_> {
    /// A variable by name.
    pub fn get(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }

    /// The names of the file's variables, for messages (and how many elements had none that could be read).
    pub fn names(&self) -> String {
        let names: Vec<String> = self.variables.iter().filter(|v| !v.name.is_empty()).map(|v| crate::text::one_line(&v.name)).collect();
        let unread = self.variables.iter().filter(|v| v.class == 0).count();
        let list = if names.is_empty() { "none".to_string() } else { names.join(", ") };
        match unread {
            0 => list,
            k => format!("{list}; {k} element(s) could not be read: damaged, or of a kind kilc does not know"),
        }
    }

    /// The values of a real double or single 2-D variable; anything else is an
    /// error naming the variable (`origin: variable 'r': ...`).
    pub fn matrix(&self, var: &Variable, origin: &str) -> Result<Matrix> {
        let fail = |m: String| KilcError::input(format!("{origin}: variable '{}'", crate::text::one_line(&var.name)), m);
        let class = var.class_name();
        if var.logical || !(var.class == 6 || var.class == 7) {
            let hint = match var.class {
                1..=3 | 17 => "; save the signal itself as a variable (e.g. r = log.pos_ref)",
                8..=15 => "; save it as double(...) or single(...)",
                _ => "",
            };
            return Err(fail(format!("is {class}; kilc reads real numeric vectors or matrices (double or single){hint}")));
        }
        if var.complex {
            return Err(fail(format!("is complex ({class}); kilc reads real signals")));
        }
        if var.dims.len() != 2 {
            return Err(fail(format!("has {} dimensions ({}); expected a vector or an N x k matrix", var.dims.len(), var.size_text())));
        }
        let (rows, cols) = (var.dims[0], var.dims[1]);
        if rows <= 0 || cols <= 0 {
            return Err(fail(format!("is empty ({}): no samples", var.size_text())));
        }
        // Bounded by the declared size before anything is inflated or allocated.
        let (rows_u, cols_u) = (rows as u64, cols as u64);
        let values = rows_u.saturating_mul(cols_u);
        let most = crate::limits::MAX_DATA_BYTES / 8;
        if rows_u.max(cols_u) > crate::limits::MAX_SAMPLES as u64 || values > most {
            return Err(fail(format!(
                "is {}: more values than the limit of {} samples or {most} values in one variable",
                var.size_text(),
                crate::limits::MAX_SAMPLES
            )));
        }
        let cap = (values as usize) * 8 + crate::limits::MAT_HEADER_SLACK;
        let mut file = Vec::with_capacity(128 + 8 + pad8(var.len));
        file.extend_from_slice(format!("{:<116}", "MATLAB 5.0 MAT-file, rewritten by kilc").as_bytes());
        file.extend_from_slice(&[0u8; 8]);
        file.extend_from_slice(&self.bytes[124..128]); // version and endian mark
        let body = &self.bytes[var.at + 8..var.at + 8 + var.len];
        if var.compressed {
            let (element, err) = inflate(body, Some(cap + 1));
            if element.len() > cap {
                return Err(fail(format!(
                    "its compressed data inflates past the {} bytes its size ({}) allows: the file is damaged or not a MAT file of kilc's kind; save it again",
                    cap,
                    var.size_text()
                )));
            }
            if let Some(e) = err {
                return Err(fail(format!("{e}; the file is damaged, save it again")));
            }
            let rd = Reader { buf: &element, little: &self.bytes[126..128] == b"IM" };
            if rd.u32(0) != Some(MI_MATRIX) || rd.u32(4).is_none_or(|m| element.len() < 8 + m as usize) {
                return Err(fail("its compressed element is not a complete matrix: the file is damaged, save it again".into()));
            }
            file.extend_from_slice(&element);
        } else {
            file.extend_from_slice(&self.bytes[var.at..var.at + 8 + var.len]);
        }
        file.resize(128 + pad8(file.len() - 128), 0);
        let decoded = matfile::MatFile::parse(file.as_slice()).map_err(|e| fail(format!("cannot decode its values ({e})")))?;
        let arr = decoded.arrays().first().ok_or_else(|| fail("cannot decode its values".into()))?;
        let data: Vec<f64> = match arr.data() {
            matfile::NumericData::Double { real, imag: None } => real.clone(),
            matfile::NumericData::Single { real, imag: None } => real.iter().map(|&v| f64::from(v)).collect(),
            _ => return Err(fail(format!("cannot decode its values as {class}"))),
        };
        let (rows, cols) = (rows as usize, cols as usize);
        if data.len() as u64 != values {
            return Err(fail(format!("holds {} values for a size of {}", data.len(), var.size_text())));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite() || v.abs() > crate::limits::MAX_MAGNITUDE) {
            let what = if data[i].is_nan() {
                "NaN".to_string()
            } else if data[i].is_infinite() {
                "infinite".to_string()
            } else {
                format!(
                    "{:e}, beyond the largest magnitude kilc computes with ({:e}): its square overflows; rescale it",
                    data[i],
                    crate::limits::MAX_MAGNITUDE
                )
            };
            return Err(fail(format!("{}({},{}) is {what} (not a finite number)", var.name, i % rows + 1, i / rows + 1)));
        }
        Ok(Matrix { rows, cols, data })
    }
}

/// The log in MAT file `bytes`: kilc's signals `wanted` through `map`; `required` must be there.
///
/// A row or column vector is one trial; an `N x k` matrix is `k` trials, one per column.
pub(crate) fn read_log(bytes: &[u8], origin: &str, map: &ColumnMap, required: &[&str], wanted: &[&'static str]) -> Result<Log> {
    let cat = scan(bytes, origin)?;
    let mut log = Log { origin: origin.to_string(), signals: Default::default(), lines: None, warnings: vec![] };
    for &name in NAMES.iter().filter(|n| wanted.contains(n)) {
        let src = map.source(name);
        let label = if src.name == name {
            format!("variable '{name}'")
        } else {
            format!("variable '{}' ({name})", crate::text::one_line(&src.name))
        };
        let Some(var) = cat.get(&src.name) else {
            if required.contains(&name) || !src.given_by.is_empty() {
                let note = if src.given_by.is_empty() { String::new() } else { format!(" (for {name}, mapped by {})", src.given_by) };
                return Err(KilcError::input(
                    origin,
                    format!("missing variable '{}'{note} (the file has: {})", crate::text::one_line(&src.name), cat.names()),
                ));
            }
            continue;
        };
        let m = cat.matrix(var, origin)?;
        let (n, k) = if m.rows == 1 { (m.cols, 1) } else { (m.rows, m.cols) };
        if m.rows > 1 && m.cols > m.rows {
            return Err(KilcError::input(
                format!("{origin}: {label}"),
                format!(
                    "is {} x {}: more columns than rows; store one trial per column (N samples x k trials), e.g. save its transpose",
                    m.rows, m.cols
                ),
            ));
        }
        let mut data = m.data;
        if let Some(i) = super::apply_scale(&mut data, src.scale) {
            return Err(KilcError::input(
                format!("{origin}: {label}"),
                format!("sample {} is not finite, or beyond {:e}, after scaling", i % n + 1, crate::limits::MAX_MAGNITUDE),
            ));
        }
        log.signals.insert(name, Signal { label, n, k, data });
    }
    Ok(log)
}
