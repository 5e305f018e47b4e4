//! The workers crate's module graph is a DAG, in three layers:
//! bottom (`error`, `params`, `context`, `inputs`, `pipeline`, `diff`, the
//! MCAP codecs `mcap_io`, `mcap_map`, `mcap_write`),
//! the stage modules (which import only the bottom layer), and the top
//! (`stages`, the registry; `runner`; `scheduler`). The graph is read from
//! the `crate::<module>` paths in each source file.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    // A module is `src/<m>.rs`, or `src/<m>/` with every file below it.
    let mut modules: BTreeMap<String, String> = BTreeMap::new();
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        let stem = p.file_stem().unwrap().to_str().unwrap().to_string();
        if p.is_dir() {
            let mut text = String::new();
            for f in std::fs::read_dir(&p).unwrap() {
                let f = f.unwrap().path();
                if f.extension().is_some_and(|x| x == "rs") {
                    text.push_str(&std::fs::read_to_string(&f).unwrap());
                    text.push('\n');
                }
            }
            modules.insert(stem, text);
        } else if p.extension().is_some_and(|x| x == "rs") && stem != "lib" {
            modules.insert(stem, std::fs::read_to_string(&p).unwrap());
        }
    }
    let mut g = BTreeMap::new();
    for (m, text) in &modules {
        // Code only: doc comments may name any module.
        let text: String = text
            .lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        let mut deps = BTreeSet::new();
        for other in modules.keys() {
            if other != m
                && (text.contains(&format!("crate::{other}::"))
                    || text.contains(&format!("crate::{other};"))
                    || text.contains(&format!("crate::{other}::{{"))
                    || text.contains(&format!("crate::{{{other}")))
            {
                deps.insert(other.clone());
            }
        }
        g.insert(m.clone(), deps);
    }
    g
}

#[test]
fn workers_modules_form_a_dag() {
    let g = graph();
    assert!(g.len() >= 10, "modules found: {:?}", g.keys());
    // Kahn's algorithm: every module must be removable.
    let mut indeg: BTreeMap<&str, usize> = g.keys().map(|k| (k.as_str(), 0)).collect();
    for deps in g.values() {
        for d in deps {
            *indeg.get_mut(d.as_str()).unwrap() += 1;
        }
    }
    let mut ready: Vec<&str> = indeg
        .iter()
        .filter(|(_, n)| **n == 0)
        .map(|(k, _)| *k)
        .collect();
    let mut seen = 0;
    while let Some(m) = ready.pop() {
        seen += 1;
        for d in &g[m] {
            let n = indeg.get_mut(d.as_str()).unwrap();
            *n -= 1;
            if *n == 0 {
                ready.push(d);
            }
        }
    }
    assert_eq!(seen, g.len(), "the module graph has a cycle: {g:#?}");
}

#[test]
fn stage_modules_import_only_the_bottom_layer() {
    let g = graph();
    let bottom: BTreeSet<&str> = [
        "error",
        "params",
        "context",
        "inputs",
        "pipeline",
        "diff",
        "mcap_io",
        "mcap_map",
        "mcap_write",
    ]
    .into();
    let top: BTreeSet<&str> = ["stages", "runner", "scheduler"].into();
    for (m, deps) in &g {
        if top.contains(m.as_str()) {
            continue;
        }
        for d in deps {
            assert!(
                !top.contains(d.as_str()),
                "{m} imports the top-layer module {d}"
            );
            if !bottom.contains(m.as_str()) {
                assert!(
                    bottom.contains(d.as_str()),
                    "stage module {m} imports the stage module {d} (share code through the bottom layer)"
                );
            }
        }
    }
}

#[test]
fn only_the_registry_lists_job_kinds() {
    // The job kinds' names appear as string literals only in params.rs
    // (each params type's `JobSpec::KIND`); nothing else matches on them.
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    for name in [
        "\"fuse\"",
        "\"track-radar\"",
        "\"ego-doppler\"",
        "\"clone-version\"",
    ] {
        for e in std::fs::read_dir(&src).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                continue;
            }
            let file = p.file_name().unwrap().to_str().unwrap().to_string();
            if file == "params.rs" {
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            // Unit tests may name kinds in their inputs.
            let text = text.split("#[cfg(test)]").next().unwrap_or_default();
            let code: String = text
                .lines()
                .filter(|l| !l.trim_start().starts_with("//"))
                .collect::<Vec<_>>()
                .join("\n");
            assert!(
                !code.contains(name),
                "{file} spells the job kind {name}: use the registry (stages::JobKind)"
            );
        }
    }
}
