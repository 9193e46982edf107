//! The import picture of `src/` (docs/architecture.md): no circle between files, and each
//! layer imports only the layers below it. Read from the `crate::`/`super::` paths in each
//! file (comments and test modules left out), so a new upward import fails here; a glob
//! import of an accom module would hide an arrow, so there are none.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

mod common;

/// Module path (`hardware::rig::fields`) → source text without comments and tests.
fn modules() -> BTreeMap<String, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = BTreeMap::new();
    let mut stack = vec![root.clone()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            // A module's tests in their own file (`foo/tests.rs`) are not in the picture.
            if path.extension().is_none_or(|e| e != "rs") || path.ends_with("tests.rs") {
                continue;
            }
            let rel = path.strip_prefix(&root).unwrap().with_extension("");
            let mut parts: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if parts.last().is_some_and(|p| p == "mod") {
                parts.pop();
            }
            if parts == ["lib"] || parts == ["main"] || parts.first().is_some_and(|p| p == "cli") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let text = text.split("#[cfg(test)]\nmod tests").next().unwrap();
            let code: String = text
                .lines()
                .filter(|l| !l.trim_start().starts_with("//"))
                .collect::<Vec<_>>()
                .join("\n");
            out.insert(parts.join("::"), code);
        }
    }
    out
}

/// The module a `crate::…`/`super::…` path names, as the longest known prefix.
fn resolve(modules: &BTreeMap<String, String>, from: &str, path: &[&str]) -> Option<String> {
    let (mut base, rest): (Vec<&str>, &[&str]) = match *path.first()? {
        "crate" => (Vec::new(), &path[1..]),
        "super" => {
            let mut base: Vec<&str> = from.split("::").collect();
            let mut rest = path;
            while rest.first() == Some(&"super") {
                base.pop();
                rest = &rest[1..];
            }
            (base, rest)
        }
        _ => return None,
    };
    let start = base.len();
    base.extend(rest);
    let k = (start..=base.len())
        .rev()
        .find(|k| modules.contains_key(&base[..*k].join("::")))?;
    let module = base[..k].join("::");
    // An item a folder's mod.rs re-exports (`pub use child::Item`) is the child's.
    if let Some(item) = base.get(k) {
        for line in modules[&module]
            .lines()
            .filter(|l| l.contains("use ") && l.contains(item))
        {
            let after = line.split("use ").nth(1).unwrap_or("");
            let child = after.split("::").next().unwrap_or("");
            let inner = format!("{module}::{child}");
            if !child.is_empty() && modules.contains_key(&inner) {
                return Some(inner);
            }
        }
    }
    Some(module)
}

/// Which modules each module imports (itself left out; a child's import of its parent
/// counts, so a parent ↔ child circle shows).
fn edges(modules: &BTreeMap<String, String>) -> BTreeMap<String, BTreeSet<String>> {
    let word = |c: char| c.is_alphanumeric() || c == '_';
    let mut graph = BTreeMap::new();
    for (name, code) in modules {
        let mut to = BTreeSet::new();
        let mut add = |path: Vec<&str>| {
            if let Some(t) = resolve(modules, name, &path)
                && t != *name
            {
                to.insert(t);
            }
        };
        for (i, _) in code
            .match_indices("crate::")
            .chain(code.match_indices("super::"))
        {
            if i > 0 && code[..i].ends_with(word) {
                continue;
            }
            let tail = &code[i..];
            let end = tail
                .find(|c: char| !(word(c) || c == ':'))
                .unwrap_or(tail.len());
            let path: Vec<&str> = tail[..end].split("::").filter(|s| !s.is_empty()).collect();
            // `use super::x::{a, b}`: each item may be a module of its own.
            if tail[end..].starts_with('{') {
                let group = &tail[end + 1..tail.find('}').unwrap_or(tail.len())];
                for item in group.split(',') {
                    let item = item.trim().split([' ', ':']).next().unwrap_or("");
                    if !item.is_empty() && item != "self" {
                        let mut p = path.clone();
                        p.push(item);
                        add(p);
                    }
                }
            }
            add(path);
        }
        // `use child::…` inside a folder's mod.rs names its own child.
        for (i, _) in code.match_indices("use ") {
            let tail = &code[i + 4..];
            let first = &tail[..tail.find(|c: char| !word(c)).unwrap_or(tail.len())];
            let child = format!("{name}::{first}");
            if !first.is_empty()
                && tail[first.len()..].starts_with("::")
                && modules.contains_key(&child)
            {
                to.insert(child);
            }
        }
        graph.insert(name.clone(), to);
    }
    graph
}

/// The layer of a module: its top-level folder, ranked from the bottom.
fn rank(module: &str) -> usize {
    match module.split("::").next().unwrap() {
        "base" => 0,
        "optics" | "plot" => 1,
        "hardware" => 2,
        "render" | "extract" => 3,
        "stimuli" | "simulation" => 4,
        "record" => 5,
        "analysis" | "monitor" => 6,
        "session" => 7,
        other => panic!("no layer for {other}"),
    }
}

#[test]
fn no_file_imports_a_file_that_imports_it_back() {
    let modules = modules();
    let graph = edges(&modules);
    // A circle exists if some module reaches itself; each is named by its shortest loop.
    let mut circles = BTreeSet::new();
    for start in graph.keys() {
        let mut came_from: BTreeMap<&String, &String> = BTreeMap::new();
        let mut todo: std::collections::VecDeque<&String> = graph[start].iter().collect();
        for m in &todo {
            came_from.insert(m, start);
        }
        while let Some(m) = todo.pop_front() {
            if m == start {
                let mut path = vec![start.clone()];
                let mut at = came_from[start];
                while at != start {
                    path.push(at.clone());
                    at = came_from[at];
                }
                path.push(start.clone());
                path.reverse();
                // One name per circle: rotated to start at its smallest module.
                let ring = &path[..path.len() - 1];
                let first = (0..ring.len()).min_by_key(|&i| &ring[i]).unwrap_or(0);
                let mut rotated: Vec<String> = ring[first..]
                    .iter()
                    .chain(&ring[..first])
                    .cloned()
                    .collect();
                rotated.push(rotated[0].clone());
                circles.insert(rotated.join(" → "));
                break;
            }
            for next in graph.get(m).into_iter().flatten() {
                if !came_from.contains_key(next) {
                    came_from.insert(next, m);
                    todo.push_back(next);
                }
            }
        }
    }
    assert!(circles.is_empty(), "import circles: {circles:#?}");
}

#[test]
fn layers_import_only_layers_below_them() {
    let modules = modules();
    assert!(
        modules.contains_key("base::fields"),
        "the walk found the tree"
    );
    let mut upward = Vec::new();
    for (from, to) in edges(&modules) {
        for t in to {
            let same_layer = from.split("::").next() == t.split("::").next();
            if !same_layer && rank(&t) >= rank(&from) {
                upward.push(format!("{from} → {t}"));
            }
        }
    }
    assert!(
        upward.is_empty(),
        "imports that do not point down: {upward:#?}"
    );
}

/// docs/architecture.md's layer table: each top-level room and the rooms it may import
/// (`everything below` is every room of a lower layer; `nothing of accom` is none).
fn may_import() -> BTreeMap<String, BTreeSet<String>> {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/architecture.md"))
            .unwrap();
    let rows: Vec<(usize, String, String)> = doc
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let layer: usize = cells.get(1)?.parse().ok()?;
            let room = cells.get(2)?.trim_matches('`').trim_end_matches('/');
            let room = room.trim_end_matches(".rs").to_string();
            Some((layer, room, cells.get(4)?.to_string()))
        })
        .collect();
    rows.iter()
        .filter(|(_, room, _)| room != "cli")
        .map(|(layer, room, allowed)| {
            let rooms: BTreeSet<String> = if allowed == "everything below" {
                rows.iter()
                    .filter(|(l, r, _)| l < layer && r != "cli")
                    .map(|(_, r, _)| r.clone())
                    .collect()
            } else {
                // Each room is in backticks; what follows it in parentheses is prose.
                allowed
                    .split(',')
                    .filter_map(|r| r.split('`').nth(1))
                    .map(str::to_string)
                    .collect()
            };
            (room.clone(), rooms)
        })
        .collect()
}

#[test]
fn each_room_imports_only_what_the_architecture_says_it_may() {
    let allowed = may_import();
    assert!(
        allowed.contains_key("base") && allowed["hardware"].contains("optics"),
        "the table was read: {allowed:?}"
    );
    let mut forbidden = BTreeSet::new();
    for (from, to) in edges(&modules()) {
        let room = from.split("::").next().unwrap();
        let rooms = allowed
            .get(room)
            .unwrap_or_else(|| panic!("docs/architecture.md has no row for {room}"));
        for t in to {
            let target = t.split("::").next().unwrap();
            if target != room && !rooms.contains(target) {
                forbidden.insert(format!("{from} → {t} ({room} may import {rooms:?})"));
            }
        }
    }
    assert!(
        forbidden.is_empty(),
        "imports the architecture does not allow: {forbidden:#?}"
    );
}

#[test]
fn no_glob_imports_of_accom_modules_hide_an_arrow() {
    // `use super::x::*` names no item, so an arrow (or a circle) behind it is invisible.
    let modules = modules();
    let ours = |name: &str, path: &str| {
        let first = path.split("::").next().unwrap_or("");
        ["crate", "super", "self"].contains(&first)
            || modules.contains_key(&format!("{name}::{first}"))
    };
    let globs: Vec<String> = modules
        .iter()
        .flat_map(|(name, code)| {
            code.lines()
                .map(str::trim)
                .filter_map(|l| l.strip_prefix("use "))
                .filter(|p| p.ends_with("::*;") && ours(name, p))
                .map(|p| format!("{name}: use {p}"))
                .collect::<Vec<_>>()
        })
        .collect();
    assert!(globs.is_empty(), "glob imports: {globs:#?}");
}

#[test]
fn a_file_past_600_lines_says_at_its_top_why_it_is_one_thing() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut stack = vec![root];
    let mut silent = Vec::new();
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let text = std::fs::read_to_string(&path).unwrap();
                let header: String = text
                    .lines()
                    .take_while(|l| l.starts_with("//!"))
                    .collect::<Vec<_>>()
                    .join(" ")
                    .to_lowercase();
                let says_why = ["past 600", "past 800", "one file"]
                    .iter()
                    .any(|p| header.contains(p));
                if text.lines().count() > 600 && !says_why {
                    silent.push(path.display().to_string());
                }
                if text.lines().count() > 800 {
                    silent.push(format!("{} is past 800 lines: split it", path.display()));
                }
            }
        }
    }
    assert!(
        silent.is_empty(),
        "past 600 lines with no reason at the top: {silent:#?}"
    );
}

// ── What the build pulls in: licences and duplicate crates ──────────────────────────
//
// cargo-deny's checks that work offline, done here: its advisory database is on GitHub,
// which the CI machine cannot reach, and the cargo-deny reachable from it (PyPI's 0.14)
// panics on this workspace's metadata.

/// Licences a dependency of an MIT OR Apache-2.0 program may carry (MPL-2.0: file-level
/// copyleft, `serialport`'s; changes to its files would be shared, linking is free).
const ALLOWED_LICENCES: &[&str] = &[
    "MIT",
    "Apache-2.0",
    "BSD-2-Clause",
    "BSD-3-Clause",
    "ISC",
    "Zlib",
    "Unlicense",
    "0BSD",
    "BSL-1.0",
    "Unicode-3.0",
    "MPL-2.0",
];

/// Whether the SPDX expression `text` (with crates.io's old `A/B` for `A OR B`) can be
/// met with allowed licences: OR takes any side, AND needs both, WITH keeps the licence.
fn licence_allowed(text: &str) -> bool {
    let spaced = text
        .replace('/', " OR ")
        .replace('(', " ( ")
        .replace(')', " ) ");
    let tokens: Vec<&str> = spaced.split_whitespace().collect();
    fn any(tokens: &[&str], at: &mut usize) -> bool {
        let mut ok = all(tokens, at);
        while tokens.get(*at) == Some(&"OR") {
            *at += 1;
            ok |= all(tokens, at);
        }
        ok
    }
    fn all(tokens: &[&str], at: &mut usize) -> bool {
        let mut ok = one(tokens, at);
        while tokens.get(*at) == Some(&"AND") {
            *at += 1;
            ok &= one(tokens, at);
        }
        ok
    }
    fn one(tokens: &[&str], at: &mut usize) -> bool {
        let token = tokens.get(*at).copied().unwrap_or("");
        *at += 1;
        let ok = if token == "(" {
            let ok = any(tokens, at);
            *at += 1; // ")"
            ok
        } else {
            ALLOWED_LICENCES.contains(&token)
        };
        if tokens.get(*at) == Some(&"WITH") {
            *at += 2;
        }
        ok
    }
    let mut at = 0;
    any(&tokens, &mut at) && at == tokens.len()
}

#[test]
fn licence_expressions_are_read_as_spdx_says() {
    assert!(licence_allowed("MIT OR Apache-2.0"));
    assert!(licence_allowed("MIT/Apache-2.0"));
    assert!(licence_allowed("(MIT OR Apache-2.0) AND Unicode-3.0"));
    assert!(licence_allowed("Apache-2.0 WITH LLVM-exception OR MIT"));
    assert!(licence_allowed("MIT OR GPL-3.0-only"));
    assert!(!licence_allowed("GPL-3.0-only"));
    assert!(!licence_allowed("MIT AND GPL-3.0-only"));
    assert!(!licence_allowed("LGPL-2.1-or-later"));
}

fn cargo(args: &[&str]) -> String {
    common::ok(
        &std::process::Command::new(env!("CARGO"))
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .unwrap(),
    )
}

#[test]
fn every_dependency_has_a_licence_the_program_can_ship_with() {
    let metadata: serde_json::Value = serde_json::from_str(&cargo(&[
        "metadata",
        "--format-version",
        "1",
        "--locked",
        "--all-features",
    ]))
    .unwrap();
    let refused: Vec<String> = metadata["packages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| !p["license"].as_str().is_some_and(licence_allowed))
        .map(|p| format!("{} {}: {}", p["name"], p["version"], p["license"]))
        .collect();
    assert!(
        refused.is_empty(),
        "licences outside the allowed list: {refused:#?}"
    );
}

/// Crates built twice on Linux, each because two of our dependencies ask for different
/// major versions (none of them ours to change).
const KNOWN_DUPLICATES: &[(&str, &str)] = &[
    ("bitflags", "1.x by nix (serialport), 2.x by the rest"),
    (
        "miniz_oxide",
        "0.8 by png directly, 0.9 by flate2 (png, tiff)",
    ),
    ("syn", "3.x by clap_derive, 2.x by the other derive macros"),
];

#[test]
fn no_crate_is_built_twice_but_the_known_ones() {
    let tree = cargo(&[
        "tree",
        "--locked",
        "--duplicates",
        "--edges",
        "normal",
        "--target",
        "x86_64-unknown-linux-gnu",
        "--all-features",
        "--prefix",
        "none",
    ]);
    let mut versions: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for line in tree.lines() {
        let mut words = line.split_whitespace();
        if let (Some(name), Some(version)) = (words.next(), words.next()) {
            versions.entry(name).or_default().insert(version);
        }
    }
    let twice: BTreeSet<&str> = versions
        .iter()
        .filter(|(_, v)| v.len() > 1)
        .map(|(n, _)| *n)
        .collect();
    let known: BTreeSet<&str> = KNOWN_DUPLICATES.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        twice, known,
        "crates built in two versions (add one only with the reason it cannot be avoided)"
    );
}
