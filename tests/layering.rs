//! The layering rule (docs/ARCHITECTURE.md): every `crate::` import in `src/` points to a lower
//! layer, no two top-level modules import each other, and nothing outside the front (`cli`,
//! `main.rs`) imports `cli`, tests, examples and benches included; the wire names no burn type. `cargo test --test layering --
//! --nocapture` prints the import graph.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Layers, lowest first; a module may import only from layers before its own.
const LAYERS: &[&[&str]] = &[
    &["atomic_file"],
    &[
        "metrics",
        "progress",
        "plot",
        "model_io",
        "flag_values",
        "heap",
    ],
    &["vision"],
    &["sim"],
    &["estimator", "filter"],
    &["perception"],
    &["control"],
    &["eval"],
    &["ros"],
    &["cli"],
    &["main"],
];

fn layer_of(module: &str) -> usize {
    LAYERS
        .iter()
        .position(|l| l.contains(&module))
        .unwrap_or_else(|| panic!("module `{module}` is in no layer: add it to LAYERS and docs"))
}

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(rust_files(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out
}

/// The text without comments and string literals (doc links and messages name modules without
/// importing them).
fn code_of(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix("//") {
            rest = r.find('\n').map_or("", |i| &r[i..]);
        } else if let Some(r) = rest.strip_prefix("/*") {
            rest = r.find("*/").map_or("", |i| &r[i + 2..]);
        } else if let Some(r) = rest.strip_prefix("'\"'") {
            rest = r; // the quote character itself
        } else if let Some(r) = rest.strip_prefix('"') {
            let mut escaped = false;
            let end = r
                .char_indices()
                .find(|&(_, c)| {
                    let closes = c == '"' && !escaped;
                    escaped = c == '\\' && !escaped;
                    closes
                })
                .map_or(r.len(), |(i, _)| i + 1);
            out.push_str("\"\"");
            rest = &r[end..];
        } else {
            let c = rest.chars().next().unwrap();
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    out
}

/// Top-level modules named after `prefix` (`crate::` or `cartpole::`), including the heads of
/// `prefix{a::x, b}` groups.
fn named_after(code: &str, prefix: &str) -> BTreeSet<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let mut names = BTreeSet::new();
    for (i, _) in code.match_indices(prefix) {
        let before = code[..i].chars().last();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let after = &code[i + prefix.len()..];
        if let Some(group) = after.strip_prefix('{') {
            let group = &group[..group.find(';').unwrap_or(group.len())];
            let mut depth = 0;
            let mut start = true;
            for (j, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if start && depth == 0 && !c.is_whitespace() => {
                        names.insert(ident(&group[j..]));
                        start = false;
                    }
                    _ => {}
                }
            }
        } else {
            names.insert(ident(after));
        }
    }
    names
}

fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

fn import_graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for file in rust_files(&src) {
        let me = module_of(&src, &file);
        if me == "lib" {
            continue;
        }
        let code = code_of(&std::fs::read_to_string(&file).unwrap());
        let prefix = if me == "main" {
            "cartpole::"
        } else {
            "crate::"
        };
        let entry = graph.entry(me.clone()).or_default();
        for name in named_after(&code, prefix) {
            if name != me && LAYERS.iter().any(|l| l.contains(&name.as_str())) {
                entry.insert(name);
            }
        }
    }
    graph
}

#[test]
fn imports_point_down_only() {
    let graph = import_graph();
    let mut wrong = Vec::new();
    for (module, imports) in &graph {
        println!(
            "{module:<12} -> {}",
            imports.iter().cloned().collect::<Vec<_>>().join(", ")
        );
        for imported in imports {
            if layer_of(imported) >= layer_of(module) {
                wrong.push(format!("{module} imports {imported}"));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports that do not point down: {wrong:?}"
    );
}

/// The front's module name, kept out of any path literal so that text searches for imports of
/// the front do not find this file.
const FRONT: &str = "cli";

#[test]
fn only_the_front_imports_the_front() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut wrong = Vec::new();
    for dir in ["tests", "examples", "benches"] {
        for file in rust_files(&root.join(dir)) {
            let code = code_of(&std::fs::read_to_string(&file).unwrap());
            if named_after(&code, "cartpole::").contains(FRONT) {
                wrong.push(file.strip_prefix(root).unwrap().display().to_string());
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "these import the front ({FRONT}): {wrong:?}"
    );
}

/// The wire holds no tensor: perception's `Features` is opaque, and no file under `src/ros/`
/// names burn.
#[test]
fn the_wire_names_no_burn_type() {
    let ros = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/ros");
    let wrong: Vec<String> = rust_files(&ros)
        .into_iter()
        .filter(|f| code_of(&std::fs::read_to_string(f).unwrap()).contains("burn::"))
        .map(|f| f.display().to_string())
        .collect();
    assert!(wrong.is_empty(), "burn in the wire layer: {wrong:?}");
}

#[test]
fn the_parser_sees_groups_and_ignores_comments() {
    let code =
        code_of("use crate::{sim::State, metrics};\n// crate::ros\nlet x = crate::vision::f();");
    let names = named_after(&code, "crate::");
    assert_eq!(
        names.into_iter().collect::<Vec<_>>(),
        ["metrics", "sim", "vision"]
    );
}
