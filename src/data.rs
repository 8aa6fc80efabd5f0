//! Trial logs (CSV with a header row): `r`, `e`, `f` required; `t`, `y`, `u` optional.
//!
//! A UTF-8 byte-order mark and CRLF line ends are accepted. Decimal commas,
//! non-numeric cells, NaN and inf are errors naming the line and column.
//! Unknown columns are ignored with a warning.
use crate::error::{KilcError, Result};
use std::path::Path;

/// One recorded trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// Where it came from (file name), for messages.
    pub origin: String,
    /// Reference.
    pub r: Vec<f64>,
    /// Measured tracking error.
    pub e: Vec<f64>,
    /// Feedforward applied during the trial.
    pub f: Vec<f64>,
    /// Optional time column.
    pub t: Option<Vec<f64>>,
    /// Optional measured output.
    pub y: Option<Vec<f64>>,
    /// Optional plant input.
    pub u: Option<Vec<f64>>,
    /// Warnings raised while reading (unknown columns).
    pub warnings: Vec<String>,
}

const KNOWN: [&str; 6] = ["r", "e", "f", "t", "y", "u"];

impl Trial {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.r.len()
    }

    /// True for a trial without samples (never produced by the reader).
    pub fn is_empty(&self) -> bool {
        self.r.is_empty()
    }

    /// Read a trial CSV file.
    pub fn load(path: &Path) -> Result<Trial> {
        let text = crate::io::read_text(path)?;
        Self::from_csv_str(&text, &path.display().to_string())
    }

    /// Parse trial CSV text; `origin` names the file in errors.
    pub fn from_csv_str(text: &str, origin: &str) -> Result<Trial> {
        let table = read_table_with(text, origin, &["r", "e", "f"])?;
        let mut warnings = Vec::new();
        for name in &table.headers {
            if !KNOWN.contains(&name.as_str()) {
                warnings.push(format!("{origin}:1: ignoring unknown column {}", column_label(name, None)));
            }
        }
        let need = |name: &str| -> Result<Vec<f64>> {
            table.column(name).ok_or_else(|| {
                KilcError::input(
                    format!("{origin}:1"),
                    format!("missing required column '{name}' (header has: {})", header_list(&table.headers)),
                )
            })
        };
        let r = need("r")?;
        let e = need("e")?;
        let f = need("f")?;
        Ok(Trial { origin: origin.to_string(), r, e, f, t: table.column("t"), y: table.column("y"), u: table.column("u"), warnings })
    }

    /// Write this trial as CSV (`t, r, e, f` and `y`, `u` where present).
    pub fn to_csv(&self) -> String {
        let mut out = String::new();
        let mut names = vec!["t", "r", "e", "f"];
        if self.y.is_some() {
            names.push("y");
        }
        if self.u.is_some() {
            names.push("u");
        }
        out.push_str(&names.join(","));
        out.push('\n');
        for i in 0..self.len() {
            let t = self.t.as_ref().map_or(i as f64, |t| t[i]);
            let mut row = vec![fmt(t), fmt(self.r[i]), fmt(self.e[i]), fmt(self.f[i])];
            if let Some(y) = &self.y {
                row.push(fmt(y[i]));
            }
            if let Some(u) = &self.u {
                row.push(fmt(u[i]));
            }
            out.push_str(&row.join(","));
            out.push('\n');
        }
        out
    }
}

/// Shortest round-trip representation of a float.
pub fn fmt(x: f64) -> String {
    format!("{x:e}")
}

/// A numeric table read from CSV.
#[derive(Debug, Clone)]
pub struct Table {
    /// Column names.
    pub headers: Vec<String>,
    /// Columns, each as long as the table.
    pub columns: Vec<Vec<f64>>,
}

impl Table {
    /// A column by name.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        self.headers.iter().position(|h| h == name).map(|i| self.columns[i].clone())
    }
}

/// Parse numeric CSV with a header row; every error names `origin:line`.
pub fn read_table(text: &str, origin: &str) -> Result<Table> {
    read_table_with(text, origin, &[])
}

/// [`read_table`] that first checks the header for the `required` columns, so a
/// missing column (or a file with another separator) is reported at line 1.
pub fn read_table_with(text: &str, origin: &str, required: &[&str]) -> Result<Table> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    if text.trim().is_empty() {
        return Err(KilcError::input(format!("{origin}:1"), "file is empty (expected a header row and data)"));
    }
    let mut rdr = csv::ReaderBuilder::new().has_headers(true).flexible(true).trim(csv::Trim::All).from_reader(text.as_bytes());
    let headers: Vec<String> = rdr
        .headers()
        .map_err(|e| KilcError::input(format!("{origin}:1"), format!("cannot read header: {e}")))?
        .iter()
        .map(|h| h.to_string())
        .collect();
    for (i, h) in headers.iter().enumerate() {
        if h.is_empty() {
            return Err(KilcError::input(format!("{origin}:1"), format!("header column {} is empty", i + 1)));
        }
        if headers[..i].contains(h) {
            return Err(KilcError::input(format!("{origin}:1"), format!("duplicate column name {}", column_label(h, Some(i)))));
        }
    }
    if let Some(name) = required.iter().find(|r| !headers.iter().any(|h| h == *r)) {
        let sep = [';', '\t', '|'].into_iter().find(|c| headers.len() == 1 && headers[0].contains(*c));
        let hint = sep.map_or(String::new(), |c| format!("; the separator must be ',' (this header uses {c:?})"));
        return Err(KilcError::input(
            format!("{origin}:1"),
            format!("missing required column '{name}' (header has: {}){hint}", header_list(&headers)),
        ));
    }
    let mut columns = vec![Vec::new(); headers.len()];
    for rec in rdr.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            KilcError::input(format!("{origin}:{line}"), format!("malformed CSV: {e}"))
        })?;
        let line = rec.position().map_or(0, |p| p.line());
        if rec.len() == 1 && rec.get(0) == Some("") {
            continue; // blank line
        }
        if rec.len() != headers.len() {
            return Err(KilcError::input(
                format!("{origin}:{line}"),
                format!("row has {} fields, header has {}", rec.len(), headers.len()),
            ));
        }
        for (j, cell) in rec.iter().enumerate() {
            let v = parse_cell(cell)
                .map_err(|m| KilcError::input(format!("{origin}:{line}"), format!("column {}: {m}", column_label(&headers[j], Some(j)))))?;
            columns[j].push(v);
        }
    }
    if columns.first().is_none_or(|c| c.is_empty()) {
        return Err(KilcError::input(format!("{origin}:2"), "no data rows after the header"));
    }
    Ok(Table { headers, columns })
}

/// `text` with its control characters (a quoted newline, a carriage return)
/// escaped, so that a message quoting it stays on one line.
pub(crate) fn one_line(text: &str) -> String {
    text.chars().map(|c| if c.is_control() { c.escape_default().to_string() } else { c.to_string() }).collect()
}

/// Longest column name or cell quoted in a message.
const SHOWN_CHARS: usize = 32;

/// Whether a header cell looks like a column name (short, letters, digits and
/// a little punctuation), so that a message may quote it. A line of another
/// file (`/etc/passwd` as a CSV) does not, and is not echoed.
fn looks_like_name(h: &str) -> bool {
    let ok = |c: char| c.is_alphanumeric() || " _-.()[]/%^*".contains(c);
    !h.is_empty() && h.chars().count() <= SHOWN_CHARS && h.chars().all(ok) && h.chars().next().is_some_and(|c| !c.is_whitespace())
}

/// A column for a message: `'name'` when it looks like a name, else its position.
fn column_label(h: &str, index: Option<usize>) -> String {
    match (looks_like_name(h), index) {
        (true, _) => format!("'{h}'"),
        (false, Some(j)) => format!("{} (its name is not shown: it does not look like a column name)", j + 1),
        (false, None) => "(its name is not shown: it does not look like a column name)".to_string(),
    }
}

/// The header for a message: the names that look like names, and how many do not.
fn header_list(headers: &[String]) -> String {
    let names: Vec<&str> = headers.iter().filter(|h| looks_like_name(h)).map(String::as_str).take(12).collect();
    let shown = headers.iter().filter(|h| looks_like_name(h)).count();
    let others = headers.len() - shown;
    let mut text = names.join(", ");
    if shown > names.len() {
        text.push_str(&format!(", ... ({shown} names)"));
    }
    match (shown, others) {
        (0, _) => "no column names; the first line is not a header of names".to_string(),
        (_, 0) => text,
        (_, n) => format!("{text} and {n} column(s) whose names do not look like names"),
    }
}

fn parse_cell(cell: &str) -> std::result::Result<f64, String> {
    let shown = if cell.chars().count() <= SHOWN_CHARS {
        format!("'{}'", one_line(cell))
    } else {
        format!("a cell of {} characters (not shown)", cell.chars().count())
    };
    if cell.is_empty() {
        return Err("empty cell".into());
    }
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("{shown} is {} (not a finite number)", if v.is_nan() { "NaN" } else { "infinite" })),
        Err(_) if cell.contains(',') && cell.replace(',', ".").parse::<f64>().is_ok() => {
            Err(format!("{shown} uses a decimal comma; use '.' as the decimal separator"))
        }
        Err(_) => Err(format!("cannot parse {shown} as a number")),
    }
}
