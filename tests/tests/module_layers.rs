//! The house's import rules, read from the source: no two modules of a crate import each other
//! (directly or through others), and the recorder's layers only import the layers below them.
//!
//! A module's imports are the `crate::`, `super::` and `self::` paths in its code (comments and
//! its `#[cfg(test)] mod tests` left out). An import of an item of a module is an edge between
//! the two modules' folders at the level where their paths part: `sim/world.rs` using
//! `crate::station::arm` makes `sim → station`; `sim/world.rs` using `super::settle` makes
//! `sim/world → sim/settle`. A module using its own folder's `mod.rs` (or a `mod.rs` re-exporting
//! its children) is no edge: a folder's `mod.rs` is its interface.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A module path inside a crate: `["sim", "world"]` for `src/sim/world.rs`.
type ModPath = Vec<String>;

/// Import edges between sibling modules, keyed by the importing module.
type Graph = BTreeMap<ModPath, BTreeSet<ModPath>>;

/// The recorder's layers, bottom first: a module may import only modules of its own or an
/// earlier layer (the ARCHITECTURE.md table).
const RECORDER_LAYERS: &[&[&str]] = &[
    &["clock", "lifecycle"],
    &["station"],
    &["episode"],
    &["sim"],
    &["devices"],
    &["teleop"],
    &["record", "calibration", "lerobot"],
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module a library file defines (`None` for binaries: `main.rs`, `src/bin/`).
fn module_of(src: &Path, file: &Path) -> Option<ModPath> {
    let rel = file.strip_prefix(src).expect("file under src");
    let mut parts: Vec<String> = rel
        .iter()
        .map(|c| c.to_string_lossy().into_owned())
        .collect();
    if parts.first().is_some_and(|p| p == "bin") || parts == ["main.rs"] {
        return None;
    }
    let last = parts.pop().expect("a file name");
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    Some(parts)
}

/// The file's code without comments and without its test module.
fn code_of(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    };
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Every path that starts with `crate`, `super` or `self`, as its segments; a `{…}` group
/// gives one path per item (first segment of each).
fn paths_in(code: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let chars: Vec<char> = code.chars().collect();
    let mut i = 0;
    while i < chars.len() {
        let starts = ["crate::", "super::", "self::"].iter().find(|k| {
            let k: Vec<char> = k.chars().collect();
            chars[i..].starts_with(&k) && (i == 0 || !is_ident(chars[i - 1]) && chars[i - 1] != ':')
        });
        let Some(_) = starts else {
            i += 1;
            continue;
        };
        // Read `seg(::seg)*`, then an optional `::{a, b::c}` group.
        let mut segs = Vec::new();
        let mut j = i;
        loop {
            let s = j;
            while j < chars.len() && is_ident(chars[j]) {
                j += 1;
            }
            segs.push(chars[s..j].iter().collect::<String>());
            if chars[j..].starts_with(&[':', ':']) && j + 2 < chars.len() && is_ident(chars[j + 2])
            {
                j += 2;
            } else {
                break;
            }
        }
        if chars[j..].starts_with(&[':', ':', '{']) {
            let close = chars[j..]
                .iter()
                .position(|&c| c == '}')
                .map_or(chars.len(), |p| j + p);
            let group: String = chars[j + 3..close].iter().collect();
            for item in group.split(',') {
                let first: String = item.trim().chars().take_while(|&c| is_ident(c)).collect();
                let mut p = segs.clone();
                if !first.is_empty() && first != "self" {
                    p.push(first);
                }
                out.push(p);
            }
            j = close;
        } else {
            out.push(segs);
        }
        i = j.max(i + 1);
    }
    out
}

/// The sibling-import graph of the crate whose sources are in `src`, at every folder level.
fn import_graph(src: &Path) -> Graph {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let modules: BTreeMap<ModPath, PathBuf> = files
        .iter()
        .filter_map(|f| module_of(src, f).map(|m| (m, f.clone())))
        .collect();
    let mut graph = Graph::new();
    for (m, file) in &modules {
        let text =
            std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        for path in paths_in(&code_of(&text)) {
            let mut base: ModPath = match path[0].as_str() {
                "crate" => Vec::new(),
                "super" => m[..m.len().saturating_sub(1)].to_vec(),
                _ => m.clone(),
            };
            let mut rest = &path[1..];
            while rest.first().is_some_and(|s| s == "super") {
                base.pop();
                rest = &rest[1..];
            }
            base.extend(rest.iter().cloned());
            // The longest prefix that is a module.
            let Some(target) = (0..=base.len())
                .rev()
                .map(|n| base[..n].to_vec())
                .find(|p| modules.contains_key(p))
            else {
                continue;
            };
            let common = m.iter().zip(&target).take_while(|(a, b)| a == b).count();
            if common == m.len() || common == target.len() {
                continue; // one is the other's folder interface
            }
            graph
                .entry(m[..=common].to_vec())
                .or_default()
                .insert(target[..=common].to_vec());
        }
    }
    graph
}

/// The graph's cycles: each strongly connected set of more than one module, as `a/b` names.
fn cycles(graph: &Graph) -> Vec<Vec<String>> {
    // Kosaraju's two passes over an explicit stack.
    let nodes: BTreeSet<&ModPath> = graph.keys().chain(graph.values().flatten()).collect();
    let empty = BTreeSet::new();
    let next = |n: &ModPath| graph.get(n).unwrap_or(&empty).clone();
    let mut order = Vec::new();
    let mut seen = BTreeSet::new();
    for &start in &nodes {
        if !seen.insert(start.clone()) {
            continue;
        }
        let mut stack = vec![(start.clone(), next(start).into_iter().collect::<Vec<_>>())];
        while let Some((node, todo)) = stack.last_mut() {
            if let Some(n) = todo.pop() {
                if seen.insert(n.clone()) {
                    let succ = next(&n).into_iter().collect();
                    stack.push((n, succ));
                }
            } else {
                order.push(node.clone());
                stack.pop();
            }
        }
    }
    let mut reverse: Graph = Graph::new();
    for (a, bs) in graph {
        for b in bs {
            reverse.entry(b.clone()).or_default().insert(a.clone());
        }
    }
    let mut assigned = BTreeSet::new();
    let mut out = Vec::new();
    for start in order.into_iter().rev() {
        if !assigned.insert(start.clone()) {
            continue;
        }
        let mut component = vec![start.join("/")];
        let mut stack = vec![start];
        while let Some(n) = stack.pop() {
            for p in reverse.get(&n).unwrap_or(&empty) {
                if assigned.insert(p.clone()) {
                    component.push(p.join("/"));
                    stack.push(p.clone());
                }
            }
        }
        if component.len() > 1 {
            component.sort();
            out.push(component);
        }
    }
    out
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

#[test]
fn no_two_modules_of_a_crate_import_each_other() {
    for krate in ["assets", "recorder", "model", "viewer", "app"] {
        let graph = import_graph(&workspace().join(krate).join("src"));
        assert!(
            !graph.is_empty() || krate == "assets",
            "{krate}: no imports found"
        );
        let found = cycles(&graph);
        assert!(
            found.is_empty(),
            "{krate}/src: modules that import each other: {found:?}"
        );
    }
}

#[test]
fn the_recorder_layers_import_only_the_layers_below() {
    let layer_of = |name: &str| {
        RECORDER_LAYERS
            .iter()
            .position(|l| l.contains(&name))
            .unwrap_or_else(|| panic!("recorder/src/{name}: in no layer of RECORDER_LAYERS"))
    };
    let graph = import_graph(&workspace().join("recorder/src"));
    let mut upward = Vec::new();
    for (from, tos) in graph.iter().filter(|(m, _)| m.len() == 1) {
        for to in tos {
            if layer_of(&to[0]) > layer_of(&from[0]) {
                upward.push(format!("{} → {}", from[0], to[0]));
            }
        }
    }
    assert!(
        upward.is_empty(),
        "recorder: imports of a higher layer: {upward:?}"
    );
}

/// The check itself: a crate with `a` importing `b`, `b/x` importing `c` and `c` importing
/// `a` through a group has one cycle; without `c`'s import it has none.
#[test]
fn a_cycle_through_three_modules_and_a_use_group_is_found() {
    let dir = tempfile::tempdir().expect("temp dir");
    let src = dir.path();
    let write = |rel: &str, text: &str| {
        let p = src.join(rel);
        std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
        std::fs::write(p, text).expect("write");
    };
    write("lib.rs", "pub mod a;\npub mod b;\npub mod c;\n");
    write("a.rs", "use crate::b::x::Thing;\n");
    write("b/mod.rs", "pub mod x;\npub use x::Thing;\n");
    write(
        "b/x.rs",
        "pub struct Thing;\n// use crate::a::Nothing; (a comment)\nfn f() -> crate::c::C { todo!() }\n",
    );
    write(
        "c.rs",
        "use crate::{a, b};\npub struct C;\n#[cfg(test)]\nmod tests {\n    use crate::b::x;\n}\n",
    );
    assert_eq!(cycles(&import_graph(src)), vec![vec!["a", "b", "c"]]);
    write(
        "c.rs",
        "pub struct C;\n#[cfg(test)]\nmod tests {\n    use crate::a;\n}\n",
    );
    assert!(cycles(&import_graph(src)).is_empty());
    // Siblings inside a folder count too.
    write("b/y.rs", "use super::x::Thing;\n");
    write("b/x.rs", "pub struct Thing;\nuse super::y;\n");
    write("b/mod.rs", "pub mod x;\npub mod y;\n");
    assert_eq!(cycles(&import_graph(src)), vec![vec!["b/x", "b/y"]]);
}

/// The dependency names a `Cargo.toml` declares in `section` (`dependencies`, …), with `-` as
/// `_` (the name code uses).
fn declared(manifest: &str, section: &str) -> Vec<String> {
    let mut inside = false;
    let mut out = Vec::new();
    for line in manifest.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            inside = line == format!("[{section}]");
        } else if inside && let Some((name, _)) = line.split_once('=') {
            // `name = "1"`, `name = { … }` or `name.workspace = true`.
            let name = name.trim().split('.').next().unwrap_or_default();
            if !name.is_empty() && !name.starts_with('#') {
                out.push(name.replace('-', "_"));
            }
        }
    }
    out
}

/// The `.rs` files under `dirs`, with the modules they pull in from elsewhere by
/// `#[path = "…"]` (a test fixture shared between crates), recursively.
fn code_files(dirs: &[PathBuf]) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for d in dirs.iter().filter(|d| d.is_dir()) {
        rust_files(d, &mut files);
    }
    let mut i = 0;
    while i < files.len() {
        let text = std::fs::read_to_string(&files[i]).unwrap_or_default();
        let base = files[i].parent().expect("a file's folder").to_path_buf();
        for (at, _) in text.match_indices("#[path = \"") {
            let rest = &text[at + 10..];
            let Some(end) = rest.find('"') else { continue };
            let target = base.join(&rest[..end]);
            let mut more = Vec::new();
            match target.file_name().is_some_and(|n| n == "mod.rs") {
                true => rust_files(target.parent().expect("mod.rs has a folder"), &mut more),
                false => more.push(target),
            }
            for f in more {
                if f.is_file() && !files.contains(&f) {
                    files.push(f);
                }
            }
        }
        i += 1;
    }
    files
}

fn sources_mention(files: &[PathBuf], name: &str) -> bool {
    files.iter().any(|f| {
        let text = std::fs::read_to_string(f).unwrap_or_default();
        text.match_indices(name).any(|(i, _)| {
            let before = text[..i].chars().next_back();
            let after = text[i + name.len()..].chars().next();
            !before.is_some_and(is_ident) && !after.is_some_and(is_ident)
        })
    })
}

/// No crate declares a dependency its code does not name (what `cargo machete` checks).
#[test]
fn every_declared_dependency_is_used() {
    let mut unused = Vec::new();
    for krate in ["assets", "recorder", "model", "viewer", "app", "tests"] {
        let dir = workspace().join(krate);
        let manifest = std::fs::read_to_string(dir.join("Cargo.toml")).expect("Cargo.toml");
        let lib = [dir.join("src")];
        let all = ["src", "tests", "benches", "examples"].map(|d| dir.join(d));
        for (section, dirs) in [("dependencies", &lib[..]), ("dev-dependencies", &all[..])] {
            let files = code_files(dirs);
            for name in declared(&manifest, section) {
                if !sources_mention(&files, &name) {
                    unused.push(format!("{krate}: [{section}] {name}"));
                }
            }
        }
    }
    assert!(
        unused.is_empty(),
        "declared but never named in code: {unused:?}"
    );
}
