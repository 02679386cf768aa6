//! The shape of the workspace (ARCHITECTURE.md, "The crates"), checked so
//! that it does not regress unseen: every crate imports only crates of the
//! layers below its own, the modules of each crate import each other
//! without a cycle, no crate holds more than 30 % of the code, and the
//! command line stays thin.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers, from the bottom up; a crate may depend on crates of lower
/// layers only.
const LAYERS: &[&[&str]] = &[
    &["shared-types"],
    &["agent", "supervisor", "wire"],
    &["nodes", "bridge"],
    &["scenario"],
    &["factory"],
    &["engines"],
    &["record"],
    &["studies"],
    &["orchestrator"],
    &["tests"],
];

/// Largest share of the workspace's lines of code one crate may hold.
const MAX_SHARE: f64 = 0.30;
/// Most lines of the `orchestrator` crate (the command line).
const MAX_CLI_LINES: usize = 2000;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

fn layer(name: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&name))
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The workspace crates named in `[dependencies]` of `krate`'s manifest.
fn dependencies(krate: &str) -> Vec<String> {
    let text = read(&root().join(krate).join("Cargo.toml"));
    let mut deps = Vec::new();
    let mut inside = false;
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            inside = line == "[dependencies]";
            continue;
        }
        let name = line.split(['.', ' ', '=']).next().unwrap_or("");
        if inside && layer(name).is_some() {
            deps.push(name.to_string());
        }
    }
    deps
}

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn lines_of(krate: &str) -> usize {
    let mut files = Vec::new();
    for sub in ["src", "benches"] {
        sources(&root().join(krate).join(sub), &mut files);
    }
    files.iter().map(|f| read(f).lines().count()).sum()
}

/// The module a file of `src` belongs to: its first path component (`lib`
/// and `main` are the crate root).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap_or(file);
    let first = rel
        .components()
        .next()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .unwrap_or_default();
    first.trim_end_matches(".rs").to_string()
}

/// A cycle among the top-level modules of the crate whose sources are in
/// `src` (`crate::m` read as an import of `m`, unit tests left out), if any:
/// its modules in order.
fn module_cycle(src: &Path) -> Option<Vec<String>> {
    let mut files = Vec::new();
    sources(src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in &files {
        let from = module_of(src, f);
        // A file's unit tests may use what its module's users do.
        let whole = read(f);
        let text = whole.split("#[cfg(test)]\nmod tests").next().unwrap_or("");
        let edges = graph.entry(from.clone()).or_default();
        for (i, _) in text.match_indices("crate::") {
            let before = text[..i].chars().next_back();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            let to: String = text[i + 7..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !to.is_empty() && to != from && to != "lib" {
                edges.insert(to);
            }
        }
    }
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        match state.get(m) {
            Some(1) => {
                let at = path.iter().position(|x| x == m).unwrap_or(0);
                let mut cycle = path[at..].to_vec();
                cycle.push(m.to_string());
                return Some(cycle);
            }
            Some(_) => return None,
            None => {}
        }
        state.insert(m.to_string(), 1);
        path.push(m.to_string());
        for to in graph.get(m).into_iter().flatten() {
            if graph.contains_key(to) {
                if let Some(c) = visit(to, graph, state, path) {
                    return Some(c);
                }
            }
        }
        path.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in graph.keys() {
        if let Some(c) = visit(m, &graph, &mut state, &mut Vec::new()) {
            return Some(c);
        }
    }
    None
}

fn crates() -> impl Iterator<Item = &'static str> {
    LAYERS.iter().flat_map(|l| l.iter().copied())
}

#[test]
fn every_crate_imports_only_the_layers_below_it() {
    let members = read(&root().join("Cargo.toml"));
    for krate in crates() {
        assert!(
            members.contains(&format!("\"{krate}\"")),
            "{krate} is not a member"
        );
        let own = layer(krate).unwrap_or(0);
        for dep in dependencies(krate) {
            let theirs = layer(&dep).unwrap_or(usize::MAX);
            assert!(
                theirs < own,
                "{krate} (layer {own}) depends on {dep} (layer {theirs})"
            );
        }
    }
    // Every member is in a layer.
    let listed: BTreeSet<&str> = crates().collect();
    let start = members.find("members").unwrap_or(0);
    let end = members[start..]
        .find(']')
        .map_or(members.len(), |e| start + e);
    for m in members[start..end].split('"').skip(1).step_by(2) {
        assert!(listed.contains(m), "member {m} is in no layer");
    }
}

#[test]
fn no_crate_has_a_cycle_among_its_modules() {
    for krate in crates() {
        if let Some(c) = module_cycle(&root().join(krate).join("src")) {
            panic!(
                "{krate}: modules import each other in a circle: {}",
                c.join(" -> ")
            );
        }
    }
}

#[test]
fn no_crate_holds_more_than_its_share_and_the_command_line_stays_thin() {
    let lines: Vec<(&str, usize)> = crates()
        .filter(|&c| c != "tests")
        .map(|c| (c, lines_of(c)))
        .collect();
    let total: usize = lines.iter().map(|(_, n)| n).sum();
    for (c, n) in &lines {
        let share = *n as f64 / total as f64;
        assert!(
            share <= MAX_SHARE,
            "{c}: {n} of {total} lines ({:.0} %)",
            share * 100.0
        );
    }
    let cli = lines_of("orchestrator");
    assert!(
        cli <= MAX_CLI_LINES,
        "orchestrator: {cli} lines (at most {MAX_CLI_LINES})"
    );
}

/// The guards guard: a cycle is found where there is one.
#[test]
fn a_cycle_is_found_where_there_is_one() {
    let dir = std::env::temp_dir().join(format!("agv-shape-{}", std::process::id()));
    let src = dir.join("cyclic").join("src");
    std::fs::create_dir_all(&src).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(src.join("a.rs"), "use crate::b::B;\n").unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(src.join("b.rs"), "pub fn f() { crate::a::g() }\n")
        .unwrap_or_else(|e| panic!("{e}"));
    let found = module_cycle(&src);
    std::fs::write(src.join("b.rs"), "pub fn f() {}\n").unwrap_or_else(|e| panic!("{e}"));
    let none = module_cycle(&src);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(found, Some(vec!["a".into(), "b".into(), "a".into()]));
    assert_eq!(none, None);
}
