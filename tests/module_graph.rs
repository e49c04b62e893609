//! The crate's module graph follows the data's path: no cycle between the top-level modules,
//! and each stage imports only the stages it consumes (the layering in the README's
//! "Architecture" section). Read from the `crate::` paths in `src/` (comments excluded), so a
//! new import that breaks the layering fails here, not in review.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// What each top-level module may import (besides itself). `pipeline` is the application
/// layer and may import anything.
const ALLOWED: &[(&str, &[&str])] = &[
    ("util", &[]),
    ("dataset", &["util"]),
    ("tracker", &["dataset", "util"]),
    ("log", &["dataset", "tracker", "util"]),
    ("model", &["tracker", "dataset", "util"]),
    ("viz", &["dataset", "tracker", "util"]),
    ("eval", &["dataset", "log", "tracker", "util"]),
    ("report", &["eval", "util"]),
    (
        "train",
        &[
            "dataset", "log", "tracker", "model", "eval", "report", "util",
        ],
    ),
    ("pipeline", &["*"]),
    // The binaries' shared front end: it classifies every stage's errors.
    ("cli", &["*"]),
];

fn top_module(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy()
        .to_string();
    first.trim_end_matches(".rs").to_string()
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// `crate::<name>` occurrences in code (not in `//` comments), including every top-level
/// name of a `use crate::{a::x, b::{y, z}}` group, over several lines.
fn imports(text: &str) -> BTreeSet<String> {
    let code: String = text
        .lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n");
    let ident = |s: &str| -> String {
        s.trim_start()
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = BTreeSet::new();
    let mut rest = code.as_str();
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        if let Some(group) = after.strip_prefix('{') {
            // Split the group at its top-level commas.
            let (mut depth, mut start) = (0usize, 0usize);
            for (k, ch) in group.char_indices() {
                match ch {
                    '{' => depth += 1,
                    '}' if depth == 0 => {
                        out.insert(ident(&group[start..k]));
                        break;
                    }
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        out.insert(ident(&group[start..k]));
                        start = k + 1;
                    }
                    _ => {}
                }
            }
        } else {
            out.insert(ident(after));
        }
        rest = after;
    }
    out.remove("");
    out
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let modules: BTreeSet<String> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir() || p.extension().is_some_and(|x| x == "rs"))
        .map(|p| top_module(&src, &p))
        .filter(|m| m != "bin" && m != "lib" && m != "main")
        .collect();
    let mut g: BTreeMap<String, BTreeSet<String>> = modules
        .iter()
        .map(|m| (m.clone(), BTreeSet::new()))
        .collect();
    for f in files {
        let m = top_module(&src, &f);
        if !modules.contains(&m) {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        for dep in imports(&text) {
            if dep != m && modules.contains(&dep) {
                g.get_mut(&m).unwrap().insert(dep);
            }
        }
    }
    g
}

fn find_cycle(g: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(n.to_string(), 1);
        stack.push(n.to_string());
        for d in &g[n] {
            match state.get(d.as_str()).copied().unwrap_or(0) {
                1 => {
                    let i = stack.iter().position(|s| s == d).unwrap();
                    let mut c = stack[i..].to_vec();
                    c.push(d.clone());
                    return Some(c);
                }
                0 => {
                    if let Some(c) = visit(d, g, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in g.keys() {
        if state.get(n.as_str()).copied().unwrap_or(0) == 0 {
            let mut stack = Vec::new();
            if let Some(c) = visit(n, g, &mut state, &mut stack) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn no_cycle_between_top_level_modules() {
    let g = graph();
    assert!(
        g.contains_key("tracker") && g.contains_key("pipeline"),
        "{g:?}"
    );
    if let Some(c) = find_cycle(&g) {
        panic!("module cycle: {}\nfull graph: {g:#?}", c.join(" -> "));
    }
}

#[test]
fn each_stage_imports_only_what_it_consumes() {
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    let mut bad = Vec::new();
    for (m, deps) in graph() {
        let Some(ok) = allowed.get(m.as_str()) else {
            bad.push(format!("module `{m}` is not in ALLOWED (tests/module_graph.rs): give it its place in the layering"));
            continue;
        };
        for d in deps {
            if !ok.contains(&"*") && !ok.contains(&d.as_str()) {
                bad.push(format!("`{m}` imports `{d}`"));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "layering violations:\n  {}",
        bad.join("\n  ")
    );
}

/// The checker itself: a cycle and a grouped import are seen.
#[test]
fn checker_finds_a_cycle_and_grouped_imports() {
    assert_eq!(
        imports("use crate::{\n    dataset::{RadarPoint, Clip},\n    log::LogReader,\n};\n// crate::viz in a comment\nlet x = crate::util::f();"),
        ["dataset", "log", "util"].iter().map(|s| s.to_string()).collect()
    );
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    g.insert("a".into(), ["b".to_string()].into());
    g.insert("b".into(), ["c".to_string()].into());
    g.insert("c".into(), ["a".to_string()].into());
    assert_eq!(find_cycle(&g).unwrap(), vec!["a", "b", "c", "a"]);
    g.get_mut("c").unwrap().clear();
    assert!(find_cycle(&g).is_none());
}
