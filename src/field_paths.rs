//! Field paths of text written one field per line, so that a parse error at
//! `ORIGIN:LINE:COLUMN` can be reported at the field the user wrote
//! (`space: families[1]`): what the Python package needs for dicts, which it
//! hands over as such text.
use crate::error::KilcError;

/// The field path of each line of TOML text as `toml::to_string` writes a
/// table (`[a.b]` headers, `key = value` lines; inline arrays and tables stay
/// on one line): the header's path for a header line, `table.key` for a key.
pub fn toml_lines(text: &str) -> Vec<String> {
    let mut table = String::new();
    text.lines()
        .map(|line| {
            let l = line.trim();
            if l.starts_with('[') {
                table = l.trim_start_matches('[').trim_end_matches(']').replace('"', "");
                table.clone()
            } else if let Some((k, _)) = l.split_once(" = ") {
                let k = k.trim().trim_matches('"');
                if table.is_empty() {
                    k.to_string()
                } else {
                    format!("{table}.{k}")
                }
            } else {
                table.clone()
            }
        })
        .collect()
}

/// An input error located at `origin:LINE[:COLUMN]`, relocated to that line's
/// field path in `paths` (`origin: kernel.lambda_x`); `origin` alone for a
/// line without a path; other errors unchanged.
pub fn relocate(e: KilcError, origin: &str, paths: &[String]) -> KilcError {
    match e {
        KilcError::Input { location, message } => {
            let line = location
                .strip_prefix(origin)
                .and_then(|rest| rest.strip_prefix(':'))
                .and_then(|rest| rest.split(':').next())
                .and_then(|l| l.parse::<usize>().ok());
            match line.and_then(|l| paths.get(l.wrapping_sub(1))) {
                Some(path) if !path.is_empty() => KilcError::input(format!("{origin}: {path}"), message),
                Some(_) => KilcError::input(origin, message),
                None => KilcError::Input { location, message },
            }
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_lines_name_headers_and_keys() {
        let text = "seed = 3\nfamilies = [\"tc\", \"dc\"]\n\n[stage1]\npoints = 64\n\n[orders.n_ac]\nmax = 40\n";
        let want = ["seed", "families", "", "stage1", "stage1.points", "stage1", "orders.n_ac", "orders.n_ac.max"];
        assert_eq!(toml_lines(text), want);
    }

    #[test]
    fn an_error_at_a_line_moves_to_its_field() {
        let paths: Vec<String> = ["", "kernel", "kernel.lambda_x"].map(String::from).to_vec();
        let at = |loc: &str| relocate(KilcError::input(loc, "bad"), "config", &paths).to_string();
        assert_eq!(at("config:3:14"), KilcError::input("config: kernel.lambda_x", "bad").to_string());
        assert_eq!(at("config:1"), KilcError::input("config", "bad").to_string());
        // No such line, another origin: unchanged.
        assert_eq!(at("config:9:1"), KilcError::input("config:9:1", "bad").to_string());
        assert_eq!(at("other:3:1"), KilcError::input("other:3:1", "bad").to_string());
    }
}
