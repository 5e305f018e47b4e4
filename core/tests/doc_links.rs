//! The repository explains itself: every documentation reference in its
//! source and documentation files points at a file that exists, and none
//! points outside the repository.
//!
//! Walks the workspace (`CARGO_MANIFEST_DIR/..`) over `*.rs`, `*.js`,
//! `*.py`, `*.sh`, `*.toml` and `*.md` files, skipping build output,
//! virtualenvs and version control, and checks:
//! - no path to notes kept beside the repository (a parent folder named
//!   `shared` with its `reference`, `spec`, `paper` or `data` folders);
//! - every root-relative mention of a Markdown file under `docs/` names a
//!   file that exists;
//! - every relative Markdown link `[text](path)` in a `*.md` file resolves
//!   from the file's own folder.
//!
//! The checks are plain functions over (file, text), so the tests at the
//! end show that each of them fails on a bad reference.

use std::path::{Path, PathBuf};

const EXTENSIONS: [&str; 6] = ["rs", "js", "py", "sh", "toml", "md"];

/// Folder names never walked (build output, virtualenvs, version control,
/// data written at run time).
fn skipped_dir(name: &str) -> bool {
    matches!(
        name,
        "target" | ".git" | "node_modules" | "radlab-data" | "corpus" | "artifacts"
    ) || name.starts_with(".venv")
}

/// The outside paths no file may use. Built from pieces so that this file
/// does not match itself.
fn forbidden() -> Vec<String> {
    let top = "shared";
    let mut v = vec![format!("../{top}/")];
    for sub in ["reference", "spec", "paper", "data"] {
        v.push(format!("{top}/{sub}"));
    }
    v
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .expect("workspace root")
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
        .map(|e| e.expect("dir entry").path())
        .collect();
    entries.sort();
    for path in entries {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            if !skipped_dir(name) {
                walk(&path, out);
            }
        } else if path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| EXTENSIONS.contains(&e))
        {
            out.push(path);
        }
    }
}

/// Line numbers (1-based) and the offending pattern of every outside path.
fn outside_paths(text: &str) -> Vec<(usize, String)> {
    let pats = forbidden();
    let mut found = Vec::new();
    for (i, line) in text.lines().enumerate() {
        for p in &pats {
            if line.contains(p.as_str()) {
                found.push((i + 1, p.clone()));
            }
        }
    }
    found
}

fn path_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/')
}

/// Root-relative mentions of Markdown files under `docs/`: `docs/` not
/// preceded by a path character (so URLs and `../docs/` links are not
/// taken), followed by path characters ending in `.md`, with the section
/// number that follows as ` §N.M`, if any.
fn docs_mentions(text: &str) -> Vec<(usize, String, Option<String>)> {
    let mut found = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut from = 0;
        while let Some(pos) = line[from..].find("docs/") {
            let start = from + pos;
            from = start + "docs/".len();
            if line[..start].chars().next_back().is_some_and(path_char) {
                continue;
            }
            let rest = &line[start..];
            let len = rest.find(|c: char| !path_char(c)).unwrap_or(rest.len());
            // A sentence may end right after the file name (a trailing full stop).
            let mention = rest[..len].trim_end_matches('.');
            if mention.ends_with(".md") {
                let section = rest[len..].strip_prefix(" §").map(|r| {
                    let n = r
                        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
                        .unwrap_or(r.len());
                    r[..n].trim_end_matches('.').to_string()
                });
                let section = section.filter(|n| !n.is_empty());
                found.push((i + 1, mention.to_string(), section));
            }
        }
    }
    found
}

/// Whether a Markdown text has a heading numbered `n` (`## 4. Title`,
/// `### 4.2 Title`).
fn has_section(text: &str, n: &str) -> bool {
    text.lines().any(|l| {
        let Some(title) = l.trim_start_matches('#').strip_prefix(' ') else {
            return false;
        };
        l.starts_with('#')
            && title
                .strip_prefix(n)
                .is_some_and(|r| r.starts_with(". ") || r.starts_with(' '))
    })
}

/// Relative link targets of a Markdown text: the `path` of every
/// `](path)` that is not a URL or an in-page anchor, without its `#anchor`.
fn relative_links(text: &str) -> Vec<(usize, String)> {
    let mut found = Vec::new();
    let mut in_code = false;
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        let mut from = 0;
        while let Some(pos) = line[from..].find("](") {
            let start = from + pos + 2;
            from = start;
            let Some(end) = line[start..].find(')') else {
                continue;
            };
            let target = line[start..start + end].trim();
            let target = target.split_whitespace().next().unwrap_or("");
            let target = target.trim_start_matches('<').trim_end_matches('>');
            if target.is_empty()
                || target.starts_with('#')
                || target.contains("://")
                || target.starts_with("mailto:")
            {
                continue;
            }
            let path = target.split('#').next().unwrap_or("");
            if !path.is_empty() {
                found.push((i + 1, path.to_string()));
            }
        }
    }
    found
}

/// Every problem of one file, as `file:line: message`.
fn problems(root: &Path, file: &Path, text: &str) -> Vec<String> {
    let shown = file
        .strip_prefix(root)
        .unwrap_or(file)
        .display()
        .to_string();
    let mut out = Vec::new();
    for (line, p) in outside_paths(text) {
        out.push(format!(
            "{shown}:{line}: `{p}` points outside the repository"
        ));
    }
    for (line, m, section) in docs_mentions(text) {
        let target = root.join(&m);
        if !target.is_file() {
            out.push(format!("{shown}:{line}: `{m}` does not exist"));
        } else if let Some(n) = section {
            let note = std::fs::read_to_string(&target).unwrap_or_default();
            if !has_section(&note, &n) {
                out.push(format!("{shown}:{line}: `{m}` has no section {n}"));
            }
        }
    }
    if file.extension().is_some_and(|e| e == "md") {
        let dir = file.parent().unwrap_or(root);
        for (line, l) in relative_links(text) {
            if !dir.join(&l).exists() {
                out.push(format!("{shown}:{line}: link `{l}` does not resolve"));
            }
        }
    }
    out
}

#[test]
fn every_documentation_reference_resolves_inside_the_repository() {
    let root = root();
    let mut files = Vec::new();
    walk(&root, &mut files);
    assert!(
        files.iter().any(|f| f.ends_with("README.md")),
        "the walk found no README.md under {}",
        root.display()
    );
    let mut all = Vec::new();
    for f in &files {
        let Ok(text) = std::fs::read_to_string(f) else {
            continue;
        };
        all.extend(problems(&root, f, &text));
    }
    assert!(
        all.is_empty(),
        "{} broken documentation reference(s):\n{}",
        all.len(),
        all.join("\n")
    );
}

#[test]
fn the_design_notes_the_source_comments_name_exist() {
    let root = root();
    for name in [
        "README.md",
        "boreas-format.md",
        "doppler.md",
        "trajectory-gp.md",
        "fusion-tracking.md",
        "metrics.md",
        "interfaces.md",
    ] {
        let p = root.join("docs/design").join(name);
        assert!(p.is_file(), "{} is missing", p.display());
    }
}

// --- the checks fail on bad references ---------------------------------------

#[test]
fn an_outside_path_is_found() {
    let top = "shared";
    let text = format!("ok line\nsee ../{top}/spec/interfaces.md\n");
    let found = outside_paths(&text);
    assert_eq!(found.len(), 2, "{found:?}"); // the parent folder and its spec folder
    assert!(found.iter().all(|(l, _)| *l == 2));
    assert!(outside_paths("memory shared by two threads").is_empty());
}

#[test]
fn a_missing_docs_file_is_reported() {
    let root = root();
    let file = root.join("core/src/lib.rs");
    // Built from pieces, so that the walk over this file does not find it.
    let missing = format!("docs/design/{}.md", "no-such-note");
    let text = format!("//! see docs/design/doppler.md §4.2 and {missing}.\n");
    let p = problems(&root, &file, &text);
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(p[0].contains(&missing), "{p:?}");
    // A section number the note does not have.
    let missing = format!("docs/design/doppler.md §{}.{}", 9, 9);
    let text = format!("//! see docs/design/doppler.md §4.2 steps 1-6 and {missing}.\n");
    let p = problems(&root, &file, &text);
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(p[0].contains("no section 9.9"), "{p:?}");
    // URLs and parent-relative paths are not root-relative mentions.
    assert!(docs_mentions("https://example.org/docs/x.md ../docs/y.md").is_empty());
}

#[test]
fn a_broken_relative_link_is_reported() {
    let root = root();
    let file = root.join("README.md");
    let missing = format!("docs/{}.md", "nowhere");
    let text = format!(
        "[a](ARCHITECTURE.md) [b]({missing}#x) [c](https://x.org/y) [d](#top)\n\
         ```\n[e](not/checked/in/code)\n```\n"
    );
    let p = problems(&root, &file, &text);
    assert_eq!(p.len(), 2, "{p:?}"); // the mention and the link
    assert!(p.iter().all(|m| m.contains(&missing)), "{p:?}");
}
