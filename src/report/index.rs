//! The `index.md` page that lists the figures and the key numbers.

/// One line of Markdown text: newlines become spaces, pipes are escaped.
fn cell(s: &str) -> String {
    s.replace(['\r', '\n'], " ").replace('|', "\\|")
}

/// Build the text of `index.md`.
///
/// `entries` are `(file name, one-line description)` of the figures, listed
/// in the given order as links with an embedded image; `key_numbers` are
/// `(quantity, value)` pairs written as a table (values are shown exactly as
/// given). Newlines in any text are replaced by spaces.
pub fn index_md(entries: &[(String, String)], key_numbers: &[(String, String)]) -> String {
    let mut out = String::from("# kilc report\n\n## Key numbers\n\n");
    if key_numbers.is_empty() {
        out.push_str("(none)\n");
    } else {
        out.push_str("| quantity | value |\n| --- | --- |\n");
        for (k, v) in key_numbers {
            out.push_str(&format!("| {} | {} |\n", cell(k), cell(v)));
        }
    }
    out.push_str("\n## Figures\n\n");
    if entries.is_empty() {
        out.push_str("(none)\n");
    }
    for (file, line) in entries {
        let file = cell(file);
        let link = file.replace(' ', "%20");
        out.push_str(&format!("- [`{file}`]({link}): {}\n\n  ![{file}]({link})\n\n", cell(line)));
    }
    out
}
