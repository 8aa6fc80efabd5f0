//! The library's boundaries, read from its source: the heavy crates stay
//! behind their features and in their folders, the front-end crates stay out
//! of the library, and no source file grows past the size a reader can hold
//! (docs/architecture.md).
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir`.
fn sources(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == "rs") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The code of a file without its comment lines (doc comments may name any crate).
fn code(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n")
}

/// Whether `code` names the crate `name` as a path (`name::...`, `use name`).
fn uses_crate(code: &str, name: &str) -> bool {
    let bytes = code.as_bytes();
    code.match_indices(name).any(|(i, _)| {
        let before = i.checked_sub(1).map(|j| bytes[j] as char);
        let boundary = before.is_none_or(|c| !(c.is_alphanumeric() || c == '_' || c == ':'));
        boundary && code[i + name.len()..].starts_with("::")
    })
}

/// The files under `src/` that use `name` and do not lie under one of `allowed`.
fn users_outside(name: &str, allowed: &[&str]) -> Vec<String> {
    let src = root().join("src");
    sources(&src)
        .into_iter()
        .filter(|p| {
            let rel = p.strip_prefix(&src).unwrap().to_string_lossy().replace('\\', "/");
            !allowed.iter().any(|a| rel.starts_with(a)) && uses_crate(&code(p), name)
        })
        .map(|p| p.display().to_string())
        .collect()
}

#[test]
fn the_crate_detector_sees_a_use_and_ignores_lookalikes() {
    assert!(uses_crate("use wgpu::Device;", "wgpu"));
    assert!(uses_crate("let x = plotters::prelude::RED;", "plotters"));
    assert!(!uses_crate("let png = 3; png.len()", "png"));
    assert!(!uses_crate("crate::report::png::x", "png"));
    assert!(!uses_crate("my_wgpu::x", "wgpu"));
}

#[test]
fn gpu_crates_stay_in_the_gpu_backend() {
    for name in ["wgpu", "bytemuck", "pollster"] {
        let outside = users_outside(name, &["backend/gpu/"]);
        assert!(outside.is_empty(), "{name} used outside src/backend/gpu/ (feature `gpu`): {outside:?}");
    }
}

#[test]
fn plotting_crates_stay_in_the_report() {
    for name in ["plotters", "dejavu", "png"] {
        let outside = users_outside(name, &["report/"]);
        assert!(outside.is_empty(), "{name} used outside src/report/ (feature `plots`): {outside:?}");
    }
}

#[test]
fn front_end_crates_stay_out_of_the_library() {
    for name in ["clap", "indicatif", "anyhow", "pyo3", "numpy"] {
        let outside = users_outside(name, &[]);
        assert!(outside.is_empty(), "{name} is a front end's crate (cli/, python/), used in the library: {outside:?}");
    }
}

#[test]
fn source_files_stay_under_600_lines() {
    let mut long = Vec::new();
    for dir in ["src", "cli/src"] {
        for p in sources(&root().join(dir)) {
            let n = std::fs::read_to_string(&p).unwrap().lines().count();
            if n >= 600 {
                long.push(format!("{} ({n} lines)", p.display()));
            }
        }
    }
    assert!(long.is_empty(), "split these files: {long:?}");
}
