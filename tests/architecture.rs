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

/// The files under `dirs` of `limit` lines or more.
fn longer_than(dirs: &[&str], limit: usize) -> Vec<String> {
    let mut long = Vec::new();
    for dir in dirs {
        for p in sources(&root().join(dir)) {
            let n = std::fs::read_to_string(&p).unwrap().lines().count();
            if n >= limit {
                long.push(format!("{} ({n} lines)", p.display()));
            }
        }
    }
    long
}

#[test]
fn source_files_stay_under_600_lines() {
    let long = longer_than(&["src", "cli/src"], 600);
    assert!(long.is_empty(), "split these files: {long:?}");
}

#[test]
fn binding_files_stay_under_400_lines() {
    // The binding only converts types: its logic lives in the library.
    let long = longer_than(&["python/src"], 400);
    assert!(long.is_empty(), "split these files: {long:?}");
}

/// The library's layers, bottom up (docs/architecture.md): a module may use
/// its own layer's modules and the layers below, never a layer above.
const LAYERS: [&[&str]; 8] = [
    &["error", "text", "linalg", "range", "rng", "field_paths"],
    &["limits", "io", "output", "data"],
    &["model", "reference", "basis"],
    &["kernel"],
    &["config", "evidence", "backend"],
    &["tune"],
    &["learning", "export", "experiment", "corpus", "report"],
    &["pipeline", "workflow"],
];

/// The top-level modules of `src/` and, for each, the top-level modules its code names as `crate::NAME`.
fn module_graph() -> std::collections::BTreeMap<String, std::collections::BTreeSet<String>> {
    let src = root().join("src");
    let mut modules = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(&src).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_stem().unwrap().to_string_lossy().to_string();
        if name == "lib" {
            continue;
        }
        let files = if p.is_dir() { sources(&p) } else { vec![p.clone()] };
        modules.insert(name, files);
    }
    let names: Vec<String> = modules.keys().cloned().collect();
    modules
        .iter()
        .map(|(name, files)| {
            let code: String = files.iter().map(|f| code(f)).collect::<Vec<_>>().join("\n");
            let used = names.iter().filter(|other| *other != name && code.contains(&format!("crate::{other}::"))).cloned().collect();
            (name.clone(), used)
        })
        .collect()
}

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

#[test]
fn every_module_has_a_layer_and_no_arrow_points_up() {
    let graph = module_graph();
    let mut wrong = Vec::new();
    for (module, used) in &graph {
        let Some(own) = layer_of(module) else {
            wrong.push(format!("src/{module} is in no layer (add it to LAYERS and docs/architecture.md)"));
            continue;
        };
        for other in used {
            match layer_of(other) {
                Some(l) if l > own => wrong.push(format!("{module} (layer {own}) uses {other} (layer {l})")),
                _ => {}
            }
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

#[test]
fn the_module_graph_has_no_loop() {
    let graph = module_graph();
    // Depth-first search; a module met again while on the path closes a loop.
    fn visit<'a>(
        m: &'a str,
        graph: &'a std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
        path: &mut Vec<&'a str>,
        done: &mut std::collections::BTreeSet<&'a str>,
        loops: &mut Vec<String>,
    ) {
        if let Some(i) = path.iter().position(|p| *p == m) {
            loops.push(format!("{} -> {m}", path[i..].join(" -> ")));
            return;
        }
        if !done.insert(m) {
            return;
        }
        path.push(m);
        for n in graph.get(m).into_iter().flatten() {
            visit(n, graph, path, done, loops);
        }
        path.pop();
    }
    let (mut done, mut loops) = (std::collections::BTreeSet::new(), Vec::new());
    for m in graph.keys() {
        visit(m, &graph, &mut Vec::new(), &mut done, &mut loops);
    }
    assert!(loops.is_empty(), "loops in the module graph: {loops:#?}");
}

#[test]
fn every_tuning_constant_is_documented_where_its_phase_lives() {
    // The tuner's constants stay in the phase file that uses them, each with a
    // doc comment saying what it bounds (issue 34: no undocumented knobs).
    let mut bare = Vec::new();
    for p in sources(&root().join("src/tune")) {
        let text = std::fs::read_to_string(&p).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, l) in lines.iter().enumerate() {
            let t = l.trim_start();
            let top_level = !l.starts_with(' ');
            if top_level && (t.starts_with("const ") || t.starts_with("pub const ") || t.starts_with("pub(crate) const ")) {
                let mut j = i;
                while j > 0 && lines[j - 1].trim_start().starts_with("#[") {
                    j -= 1;
                }
                if j == 0 || !lines[j - 1].trim_start().starts_with("///") {
                    bare.push(format!("{}:{}: {}", p.display(), i + 1, t));
                }
            }
        }
    }
    assert!(bare.is_empty(), "constants without a doc comment: {bare:#?}");
}
