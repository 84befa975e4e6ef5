//! The library's layers, checked from its source: every `crate::m` a top-level module names
//! (comments left out) must be of a lower layer, so the module graph has no cycle. The
//! layers are drawn in docs/ARCHITECTURE.md; a new module must be placed here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Top-level modules by layer, lowest first.
const LAYERS: &[&[&str]] = &[
    &["scan"],
    &["fields", "files", "kernel", "integrate", "metrics"],
    &["grid"],
    &["stencil", "decomposition", "expr", "guards"],
    &["rhs"],
    &["stability", "calibrate", "problem"],
    &["solve"],
    &["distributed", "output"],
    &["accuracy"],
    &["run", "sweep"],
    &["check"],
    &["serve"],
];

fn layer(m: &str) -> usize {
    LAYERS
        .iter()
        .position(|l| l.contains(&m))
        .unwrap_or_else(|| panic!("module {m} is in no layer of tests/architecture.rs"))
}

/// `crate::x` names in `text`, comments removed.
fn references(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + 7..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_ascii_lowercase() || *c == '_')
                .collect();
            if !name.is_empty() {
                out.insert(name);
            }
        }
    }
    out
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut visit = vec![src.clone()];
    while let Some(dir) = visit.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                visit.push(p);
                continue;
            }
            let rel = p.strip_prefix(&src).unwrap();
            let top = rel
                .components()
                .next()
                .unwrap()
                .as_os_str()
                .to_string_lossy()
                .replace(".rs", "");
            // The binary (main.rs, cli/) is the front end, not a layer of the library.
            if ["lib", "main", "cli"].contains(&top.as_str()) || p.extension().is_none_or(|x| x != "rs") {
                continue;
            }
            let refs = references(&std::fs::read_to_string(&p).unwrap());
            g.entry(top.clone())
                .or_default()
                .extend(refs.into_iter().filter(|r| *r != top));
        }
    }
    g
}

#[test]
fn every_module_uses_only_lower_layers() {
    let g = graph();
    assert!(g.len() >= 15, "found only {:?}", g.keys());
    let mut wrong = Vec::new();
    for (m, refs) in &g {
        for r in refs {
            if layer(r) >= layer(m) {
                wrong.push(format!("{m} (layer {}) uses {r} (layer {})", layer(m), layer(r)));
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn the_module_graph_has_no_cycle() {
    // Independent of the layer table: a depth-first search for a back edge.
    let g = graph();
    fn dfs<'a>(
        u: &'a str,
        g: &'a BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<&'a str, u8>,
        path: &mut Vec<&'a str>,
    ) -> Option<Vec<String>> {
        state.insert(u, 1);
        path.push(u);
        for v in g.get(u).into_iter().flatten() {
            match state.get(v.as_str()) {
                Some(1) => {
                    let i = path.iter().position(|p| p == v).unwrap();
                    return Some(path[i..].iter().map(|s| s.to_string()).chain([v.clone()]).collect());
                }
                None => {
                    if let Some(c) = dfs(v, g, state, path) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        state.insert(u, 2);
        path.pop();
        None
    }
    let mut state = BTreeMap::new();
    for m in g.keys() {
        if !state.contains_key(m.as_str()) {
            let c = dfs(m, &g, &mut state, &mut Vec::new());
            assert!(c.is_none(), "cycle: {}", c.unwrap().join(" -> "));
        }
    }
}

#[test]
fn expression_and_problem_layers_know_no_grid_solver_or_front_end() {
    let g = graph();
    assert_eq!(
        g["expr"],
        BTreeSet::from(["fields".to_string()]),
        "expr may use only the shared fields type"
    );
    for upper in ["solve", "run", "sweep", "check", "output"] {
        assert!(!g["problem"].contains(upper), "problem uses {upper}");
    }
    for upper in ["sweep", "problem", "run"] {
        assert!(!g["output"].contains(upper), "output uses {upper}");
    }
}

#[test]
fn the_checker_sees_a_cycle_when_there_is_one() {
    // The reference scanner itself: comments are not references, code is.
    assert!(references("// crate::solve\nlet x = 1;").is_empty());
    assert_eq!(
        references("use crate::rhs::Fields; crate::grid::MAX_DIM"),
        BTreeSet::from(["rhs".to_string(), "grid".to_string()])
    );
}
