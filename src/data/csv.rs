//! Numeric CSV with a header row, and a trial log read from it.
//!
//! A UTF-8 byte-order mark and CRLF line ends are accepted. Decimal commas,
//! non-numeric cells, NaN and inf are errors naming the line and column.
use super::columns::{ColumnMap, NAMES};
use super::{Log, Signal};
use crate::error::{KilcError, Result};
use crate::text::one_line;

/// A numeric table read from CSV.
#[derive(Debug, Clone)]
pub struct Table {
    /// Column names.
    pub headers: Vec<String>,
    /// Columns, each as long as the table.
    pub columns: Vec<Vec<f64>>,
    /// The line (1-based) of each data row, for messages.
    pub lines: Vec<u64>,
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
    let req: Vec<(&str, String)> = required.iter().map(|r| (*r, String::new())).collect();
    read_table_noted(text, origin, &req)
}

/// [`read_table_with`] where each required column has a note for the message
/// (e.g. `for r, mapped by --columns`).
fn read_table_noted(text: &str, origin: &str, required: &[(&str, String)]) -> Result<Table> {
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
    if let Some((name, note)) = required.iter().find(|(r, _)| !headers.iter().any(|h| h == *r)) {
        let sep = [';', '\t', '|'].into_iter().find(|c| headers.len() == 1 && headers[0].contains(*c));
        let hint = sep.map_or(String::new(), |c| format!("; the separator must be ',' (this header uses {c:?})"));
        let note = if note.is_empty() { String::new() } else { format!(" ({note})") };
        return Err(KilcError::input(
            format!("{origin}:1"),
            format!("missing required column '{}'{note} (header has: {}){hint}", one_line(name), header_list(&headers)),
        ));
    }
    let mut columns = vec![Vec::new(); headers.len()];
    let mut lines = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            KilcError::input(format!("{origin}:{line}"), format!("malformed CSV: {e}"))
        })?;
        let line = rec.position().map_or(0, |p| p.line());
        if rec.len() == 1 && rec.get(0) == Some("") {
            continue; // blank line
        }
        if lines.len() >= crate::limits::MAX_SAMPLES {
            return Err(KilcError::input(
                format!("{origin}:{line}"),
                format!("more data rows than the limit of {} samples", crate::limits::MAX_SAMPLES),
            ));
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
        lines.push(line);
    }
    if columns.first().is_none_or(|c| c.is_empty()) {
        return Err(KilcError::input(format!("{origin}:2"), "no data rows after the header"));
    }
    Ok(Table { headers, columns, lines })
}

/// The log in CSV `text`: kilc's columns `wanted` found through `map`; `required`
/// must be there, the others are taken when present (and must be when mapped).
pub(crate) fn read_log(text: &str, origin: &str, map: &ColumnMap, required: &[&str], wanted: &[&'static str]) -> Result<Log> {
    let mut need: Vec<(&str, String)> = Vec::new();
    let sources: Vec<_> = NAMES.iter().filter(|n| wanted.contains(n)).map(|n| (*n, map.source(n))).collect();
    for (name, src) in &sources {
        if required.contains(name) || !src.given_by.is_empty() {
            let note = if src.given_by.is_empty() { String::new() } else { format!("for {name}, mapped by {}", src.given_by) };
            need.push((src.name.as_str(), note));
        }
    }
    let table = read_table_noted(text, origin, &need)?;
    let mut log = Log { origin: origin.to_string(), signals: Default::default(), lines: Some(table.lines.clone()), warnings: vec![] };
    for name in &table.headers {
        if !map.uses(name) {
            log.warnings.push(format!("{origin}:1: ignoring unknown column {}", column_label(name, None)));
        }
    }
    for (name, src) in sources {
        let Some(mut data) = table.column(&src.name) else { continue };
        let label = if src.name == name { format!("column '{name}'") } else { format!("column '{}' ({name})", one_line(&src.name)) };
        if let Some(i) = super::apply_scale(&mut data, src.scale) {
            return Err(KilcError::input(
                format!("{origin}:{}", table.lines[i]),
                format!(
                    "{label}: {} is not finite, or beyond {:e}, after scaling",
                    fmt_scaled(&table, &src.name, i),
                    crate::limits::MAX_MAGNITUDE
                ),
            ));
        }
        log.signals.insert(name, Signal { label, n: data.len(), k: 1, data });
    }
    Ok(log)
}

fn fmt_scaled(table: &Table, name: &str, i: usize) -> String {
    table.column(name).map_or(String::new(), |c| format!("the value {} (row {})", c[i], i + 1))
}

/// Longest column name or cell quoted in a message.
const SHOWN_CHARS: usize = 32;

/// Whether a header cell looks like a column name (short, letters, digits and
/// a little punctuation), so that a message may quote it. A line of another
/// file (`/etc/passwd` as a CSV) does not, and is not echoed.
pub(crate) fn looks_like_name(h: &str) -> bool {
    let ok = |c: char| c.is_alphanumeric() || " _-.()[]/%^*".contains(c);
    !h.is_empty() && h.chars().count() <= SHOWN_CHARS && h.chars().all(ok) && h.chars().next().is_some_and(|c| !c.is_whitespace())
}

/// A column for a message: `'name'` when it looks like a name, else its position.
pub(crate) fn column_label(h: &str, index: Option<usize>) -> String {
    match (looks_like_name(h), index) {
        (true, _) => format!("'{h}'"),
        (false, Some(j)) => format!("{} (its name is not shown: it does not look like a column name)", j + 1),
        (false, None) => "(its name is not shown: it does not look like a column name)".to_string(),
    }
}

/// The header for a message: the names that look like names, and how many do not.
pub(crate) fn header_list(headers: &[String]) -> String {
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
        Ok(v) if v.is_finite() && v.abs() > crate::limits::MAX_MAGNITUDE => Err(format!(
            "{shown} is beyond the largest magnitude kilc computes with ({:e}): its square overflows; rescale the column (--columns NAME*1e-6)",
            crate::limits::MAX_MAGNITUDE
        )),
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("{shown} is {} (not a finite number)", if v.is_nan() { "NaN" } else { "infinite" })),
        Err(_) if cell.contains(',') && cell.replace(',', ".").parse::<f64>().is_ok() => {
            Err(format!("{shown} uses a decimal comma; use '.' as the decimal separator"))
        }
        Err(_) => Err(format!("cannot parse {shown} as a number")),
    }
}
