//! The crate's layers, enforced: a module of `src/` imports only modules of
//! its own layer or below, and no two files import each other in a circle.
//! The graph is read from the sources (`use crate::…` and `crate::…` paths,
//! test modules left out), as a newcomer reads it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Lowest first. A top-level module of `src/` that is in none of them fails
/// the test: a new module has to say where it stands.
const LAYERS: [(&str, &[&str]); 6] = [
    (
        "core",
        &[
            "aic",
            "control",
            "plants",
            "link",
            "metrics",
            "reference",
            "rng",
            "error",
        ],
    ),
    ("model and run description", &["model", "scenario"]),
    ("the loop", &["sim", "run"]),
    (
        "grids",
        &["sweep", "table", "network", "suite", "family", "compare"],
    ),
    (
        "services",
        &[
            "bus", "record", "registry", "observe", "wiring", "api", "cpu", "sweeps",
        ],
    ),
    ("jobs and reports", &["jobs", "report", "bench", "demo"]),
];

fn layer_of(file: &str) -> Option<usize> {
    let top = file.split('/').next()?.trim_end_matches(".rs");
    LAYERS.iter().position(|(_, names)| names.contains(&top))
}

/// `a/b.rs` and `a/b/mod.rs` are module `a::b`; `lib.rs` is the crate root.
fn module_path(file: &str) -> Vec<String> {
    let mut parts: Vec<String> = file
        .trim_end_matches(".rs")
        .split('/')
        .map(String::from)
        .collect();
    if matches!(parts.last().map(String::as_str), Some("mod" | "lib")) {
        parts.pop();
    }
    parts
}

fn source_files(dir: &Path, root: &Path, out: &mut Vec<(String, String)>) {
    for entry in std::fs::read_dir(dir).expect("src/ is readable") {
        let path: PathBuf = entry.unwrap().path();
        if path.is_dir() {
            source_files(&path, root, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let rel = path
                .strip_prefix(root)
                .unwrap()
                .to_string_lossy()
                .replace('\\', "/");
            out.push((rel, std::fs::read_to_string(&path).unwrap()));
        }
    }
}

/// The text without line comments and without `#[cfg(test)] mod … { … }` blocks.
fn without_tests(text: &str) -> String {
    let uncommented: String = text
        .lines()
        .map(|line| line.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n");
    let mut out = String::new();
    let mut rest = uncommented.as_str();
    while let Some(at) = rest.find("#[cfg(test)]") {
        let after = &rest[at + "#[cfg(test)]".len()..];
        let trimmed = after.trim_start();
        // `mod`, `pub mod` or a restricted `pub(crate) mod`, `pub(super) mod`, …
        let unrestricted = match trimmed.strip_prefix("pub(") {
            Some(restricted) => restricted
                .split_once(')')
                .map_or(trimmed, |(_, after)| after.trim_start()),
            None => trimmed.strip_prefix("pub ").unwrap_or(trimmed),
        };
        let is_mod = unrestricted.starts_with("mod ");
        let open = trimmed.find(['{', ';']);
        match (is_mod, open) {
            (true, Some(open)) if trimmed.as_bytes()[open] == b'{' => {
                out.push_str(&rest[..at]);
                let body = &trimmed[open + 1..];
                let mut depth = 1usize;
                let mut end = body.len();
                for (i, c) in body.char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = i + 1;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                rest = &body[end..];
            }
            _ => {
                out.push_str(&rest[..at + "#[cfg(test)]".len()]);
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out
}

/// `a::{b, c::{d, e}}` → `a::b`, `a::c::d`, `a::c::e`.
fn expand_use(prefix: &str, tree: &str, out: &mut Vec<String>) {
    let tree = tree.trim();
    let join = |head: &str| -> String {
        [prefix, head]
            .iter()
            .filter(|s| !s.is_empty())
            .copied()
            .collect::<Vec<_>>()
            .join("::")
    };
    match tree.find('{') {
        Some(open) if tree.ends_with('}') => {
            let head = tree[..open].trim_end_matches("::");
            let base = join(head);
            let inner = &tree[open + 1..tree.len() - 1];
            let (mut depth, mut start) = (0i32, 0usize);
            for (i, c) in inner.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        expand_use(&base, &inner[start..i], out);
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            expand_use(&base, &inner[start..], out);
        }
        _ if !tree.is_empty() => out.push(join(tree)),
        _ => {}
    }
}

fn crate_paths(body: &str) -> Vec<String> {
    let mut paths = Vec::new();
    let mut rest = body;
    while let Some(at) = rest.find("crate::") {
        let before = &rest[..at];
        let after = &rest[at + "crate::".len()..];
        let is_use = before.trim_end().ends_with("use");
        if is_use {
            let end = after.find(';').unwrap_or(after.len());
            expand_use("", &after[..end], &mut paths);
            rest = &after[end..];
        } else {
            let end = after
                .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .unwrap_or(after.len());
            paths.push(after[..end].trim_end_matches(':').to_string());
            rest = &after[end..];
        }
    }
    paths
}

/// File → the files it imports.
fn import_graph() -> BTreeMap<String, BTreeSet<String>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    source_files(&root, &root, &mut files);
    let modules: BTreeMap<Vec<String>, String> = files
        .iter()
        .map(|(f, _)| (module_path(f), f.clone()))
        .collect();
    let resolve = |path: &str| -> Option<String> {
        let segs: Vec<String> = path
            .split("::")
            .map(str::trim)
            .filter(|s| {
                !s.is_empty() && *s != "self" && s.chars().all(|c| c.is_alphanumeric() || c == '_')
            })
            .map(String::from)
            .collect();
        (1..=segs.len())
            .rev()
            .find_map(|k| modules.get(&segs[..k]).cloned())
    };
    let mut graph = BTreeMap::new();
    for (file, text) in &files {
        let mut targets = BTreeSet::new();
        if !file.ends_with("/tests.rs") && file != "tests.rs" {
            for path in crate_paths(&without_tests(text)) {
                if let Some(target) = resolve(&path) {
                    if &target != file && !target.ends_with("tests.rs") {
                        targets.insert(target);
                    }
                }
            }
        }
        graph.insert(file.clone(), targets);
    }
    graph
}

#[test]
fn every_module_imports_only_its_own_layer_or_below() {
    let graph = import_graph();
    let mut wrong = Vec::new();
    for (file, targets) in &graph {
        if file == "lib.rs" {
            continue;
        }
        let Some(from) = layer_of(file) else {
            wrong.push(format!(
                "{file}: in no layer (add its module to LAYERS in tests/it/layers.rs)"
            ));
            continue;
        };
        for target in targets {
            if target == "lib.rs" {
                continue;
            }
            match layer_of(target) {
                Some(to) if to > from => wrong.push(format!(
                    "{file} ({}) imports {target} ({})",
                    LAYERS[from].0, LAYERS[to].0
                )),
                _ => {}
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports against the layers:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn no_two_files_import_each_other_in_a_circle() {
    let graph = import_graph();
    // A file is in a circle when it reaches itself.
    let reach = |start: &str| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut stack: Vec<&String> = graph[start].iter().collect();
        while let Some(next) = stack.pop() {
            if seen.insert(next.clone()) {
                stack.extend(graph.get(next).into_iter().flatten());
            }
        }
        seen
    };
    let mut circles: BTreeSet<Vec<String>> = BTreeSet::new();
    for file in graph.keys() {
        let from_here = reach(file);
        if from_here.contains(file) {
            let circle: Vec<String> = from_here
                .iter()
                .filter(|other| reach(other).contains(file))
                .cloned()
                .collect();
            circles.insert(circle);
        }
    }
    let shown: Vec<String> = circles.iter().map(|c| c.join(" ↔ ")).collect();
    assert!(shown.is_empty(), "import circles:\n{}", shown.join("\n"));
}

/// The reader above sees what a reader of the sources sees: on a made-up file.
#[test]
fn the_reader_finds_uses_and_paths_but_not_tests_or_comments() {
    let text = "use crate::a::{b, c::{d, e}};\n\
                // use crate::commented::out;\n\
                fn f() { crate::x::y(); }\n\
                #[cfg(test)]\nmod tests { use crate::only_in_tests; }\n\
                #[cfg(test)]\npub(crate) mod helpers { use crate::restricted_tests; }\n";
    let paths = crate_paths(&without_tests(text));
    assert_eq!(paths, ["a::b", "a::c::d", "a::c::e", "x::y"]);
    assert_eq!(module_path("record/mod.rs"), ["record"]);
    assert_eq!(module_path("aic/critic.rs"), ["aic", "critic"]);
}
