//! The library's top-level modules form a layered graph: data flows one way, so no two
//! modules import each other, directly or around a loop. Reads `crate::` paths in the
//! sources (comments skipped) and fails naming a loop if there is one.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn sources(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Top-level module -> the top-level modules its code names through `crate::`.
fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap();
        let top = rel.components().next().unwrap().as_os_str().to_string_lossy().trim_end_matches(".rs").to_string();
        if top == "lib" || top == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        let deps = g.entry(top.clone()).or_default();
        for line in text.lines() {
            let code = line.split("//").next().unwrap_or("");
            let mut rest = code;
            while let Some(i) = rest.find("crate::") {
                rest = &rest[i + 7..];
                let name: String = rest.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
                if !name.is_empty() && name != top && name != "Error" && name != "Result" {
                    deps.insert(name);
                }
            }
        }
    }
    g
}

/// A path from `from` back to `to` through `g`, if one exists.
fn path_to(
    g: &BTreeMap<String, BTreeSet<String>>,
    from: &str,
    to: &str,
    seen: &mut BTreeSet<String>,
) -> Option<Vec<String>> {
    if from == to {
        return Some(vec![to.to_string()]);
    }
    if !seen.insert(from.to_string()) {
        return None;
    }
    for next in g.get(from).into_iter().flatten() {
        if let Some(mut p) = path_to(g, next, to, seen) {
            p.insert(0, from.to_string());
            return Some(p);
        }
    }
    None
}

#[test]
fn modules_import_one_way() {
    let g = graph();
    assert!(g.len() > 10, "found only {} modules under src/", g.len());
    for (m, deps) in &g {
        for d in deps {
            if let Some(p) = path_to(&g, d, m, &mut BTreeSet::new()) {
                panic!("import loop: {m} -> {}", p.join(" -> "));
            }
        }
    }
}

#[test]
fn the_loop_check_sees_a_loop() {
    let mut g = graph();
    g.entry("error".into()).or_default().insert("cli".into());
    let loops = g.get("cli").unwrap().iter().any(|d| path_to(&g, d, "cli", &mut BTreeSet::new()).is_some());
    assert!(loops, "a made-up edge error -> cli must close a loop");
}
