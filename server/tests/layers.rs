//! The server's layers, read from its source: imports only go down.
//!
//! ```text
//!   gateway             names both layers
//!   http                names core (and the base)
//!   core                names the base only; no axum, hyper or tower
//!   config, cli, patch  the base: name nothing above them
//! ```
//!
//! and no two modules of one layer reach each other in a cycle. Only code is
//! read: comment lines and everything from a file's first top-level
//! `#[cfg(test)]` on are skipped (a unit test may reach wherever it likes).
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The top-level modules a module of each layer may name, besides its own.
const MAY_NAME: &[(&str, &[&str])] = &[
    ("cli", &[]),
    ("patch", &[]),
    ("config", &["patch"]),
    ("core", &["cli", "config", "patch"]),
    ("http", &["core", "cli", "config", "patch"]),
    ("gateway", &["core", "http", "cli", "config", "patch"]),
];

/// Crates that mean HTTP; the core must not know them.
const HTTP_CRATES: &[&str] = &["axum", "hyper", "hyper_util", "tower", "tower_http"];

/// One source file: its module path (`["core", "record", "tap"]`) and its code.
struct Source {
    path: PathBuf,
    module: Vec<String>,
    code: String,
}

fn sources() -> Vec<Source> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = Vec::new();
    let mut dirs = vec![root.clone()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                dirs.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(&root).unwrap().with_extension("");
            let mut module: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if module.last().is_some_and(|m| m == "mod") {
                module.pop();
            }
            if module == ["lib"] || module == ["main"] {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            out.push(Source {
                path,
                module,
                code: code_of(&text),
            });
        }
    }
    assert!(out.len() > 20, "the server's sources were not found");
    out
}

/// `text` without comment lines and without its unit tests.
fn code_of(text: &str) -> String {
    let mut code = String::new();
    for line in text.lines() {
        if line.starts_with("#[cfg(test)]") {
            break;
        }
        if line.trim_start().starts_with("//") {
            continue;
        }
        code.push_str(line);
        code.push('\n');
    }
    code
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The path segments after each occurrence of `prefix` (a word of its own).
fn paths_after<'a>(code: &'a str, prefix: &str) -> Vec<Vec<&'a str>> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(i) = code[from..].find(prefix) {
        let at = from + i;
        from = at + prefix.len();
        if code[..at].chars().next_back().is_some_and(is_ident) {
            continue;
        }
        let mut segments = Vec::new();
        let mut rest = &code[from..];
        loop {
            let end = rest.find(|c: char| !is_ident(c)).unwrap_or(rest.len());
            if end == 0 {
                // `crate::{...}`: a group at the root hides what it names.
                if rest.starts_with('{') {
                    segments.push("{");
                }
                break;
            }
            segments.push(&rest[..end]);
            rest = &rest[end..];
            match rest.strip_prefix("::") {
                Some(r) => rest = r,
                None => break,
            }
        }
        out.push(segments);
    }
    out
}

/// The modules of this crate `src` names, as full module paths.
fn named_modules(src: &Source) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for segments in paths_after(&src.code, "crate::") {
        out.push(segments.iter().map(|s| s.to_string()).collect());
    }
    for segments in paths_after(&src.code, "super::") {
        // `super::super::x` from `core::record::tap` is `core::x`.
        let ups = 1 + segments.iter().take_while(|s| **s == "super").count();
        let base = src.module.len().saturating_sub(ups);
        let mut full: Vec<String> = src.module[..base].to_vec();
        full.extend(segments[ups - 1..].iter().map(|s| s.to_string()));
        out.push(full);
    }
    out
}

#[test]
fn no_module_names_a_layer_above_its_own() {
    let allowed: BTreeMap<&str, &[&str]> = MAY_NAME.iter().copied().collect();
    let mut wrong = Vec::new();
    for src in sources() {
        let layer = src.module[0].as_str();
        let Some(may) = allowed.get(layer) else {
            wrong.push(format!(
                "{}: top-level module `{layer}` belongs to no layer (add it to MAY_NAME)",
                src.path.display()
            ));
            continue;
        };
        for named in named_modules(&src) {
            let Some(top) = named.first() else { continue };
            if top == "{" {
                wrong.push(format!(
                    "{}: `crate::{{...}}` hides what it names; import per module",
                    src.path.display()
                ));
            } else if top != layer && !may.contains(&top.as_str()) {
                wrong.push(format!(
                    "{}: `{layer}` names `crate::{}`",
                    src.path.display(),
                    named.join("::")
                ));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports that go up:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_core_knows_no_http_crate() {
    let mut wrong = Vec::new();
    for src in sources().iter().filter(|s| s.module[0] == "core") {
        for krate in HTTP_CRATES {
            let named = paths_after(&src.code, &format!("{krate}::"));
            let used = src.code.lines().any(|l| {
                let l = l.trim_start();
                l.strip_prefix("use ")
                    .and_then(|r| r.strip_prefix(krate))
                    .is_some_and(|r| r.starts_with([';', ':', ' ']))
            });
            if !named.is_empty() || used {
                wrong.push(format!("{}: names `{krate}`", src.path.display()));
            }
        }
    }
    assert!(wrong.is_empty(), "HTTP in the core:\n{}", wrong.join("\n"));
}

/// The import graph among the modules `depth` segments deep (1: the
/// layers; 2: `core::control`, `http::ws`, …), edges within one module left out.
fn graph(depth: usize) -> BTreeMap<String, BTreeSet<String>> {
    let sources = sources();
    let known: BTreeSet<String> = sources
        .iter()
        .flat_map(|s| (1..=s.module.len()).map(|n| s.module[..n].join("::")))
        .collect();
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for src in &sources {
        let from = src.module[..depth.min(src.module.len())].join("::");
        for named in named_modules(src) {
            // The deepest known module of the path, cut to `depth`.
            let mut to: Vec<String> = named.into_iter().take(depth).collect();
            while !to.is_empty() && !known.contains(&to.join("::")) {
                to.pop();
            }
            let to = to.join("::");
            if to.is_empty() || to == from || from.starts_with(&format!("{to}::")) {
                continue;
            }
            edges.entry(from.clone()).or_default().insert(to);
        }
    }
    edges
}

/// A cycle in `edges`, if there is one.
fn find_cycle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        done: &mut BTreeSet<String>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = stack.iter().position(|n| n == node) {
            let mut cycle = stack[i..].to_vec();
            cycle.push(node.to_string());
            return Some(cycle);
        }
        if !done.insert(node.to_string()) {
            return None;
        }
        stack.push(node.to_string());
        for next in edges.get(node).into_iter().flatten() {
            if let Some(c) = visit(next, edges, done, stack) {
                return Some(c);
            }
        }
        stack.pop();
        None
    }
    let mut done = BTreeSet::new();
    edges
        .keys()
        .find_map(|n| visit(n, edges, &mut done, &mut Vec::new()))
}

#[test]
fn the_layers_and_the_modules_of_each_form_no_cycle() {
    for depth in [1, 2] {
        let edges = graph(depth);
        if let Some(cycle) = find_cycle(&edges) {
            panic!(
                "an import cycle among the modules {depth} deep: {}",
                cycle.join(" -> ")
            );
        }
    }
}

#[test]
fn the_check_sees_the_known_edges() {
    // A check that reads nothing would pass too: it must see what is there.
    let edges = graph(1);
    assert!(edges["gateway"].contains("http"), "{edges:?}");
    assert!(edges["http"].contains("core"), "{edges:?}");
    let deep = graph(2);
    assert!(deep["core::control"].contains("core::record"), "{deep:?}");
}
