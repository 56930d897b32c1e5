//! The repository's shape, kept true by tests: no file-level module cycles in any crate, and an
//! `ARCHITECTURE.md` that names every topic and every workspace member.
//!
//! The module graph is read from the sources themselves: each crate root (`src/lib.rs`,
//! `src/main.rs`, `src/bin/*.rs`) and the `mod name;` declarations under it give the files; a
//! path `crate::a::b` or `super::x` in a file is an edge to the module file it names. A module's
//! references into its own sub-modules are containment, not edges (a parent re-exports its
//! children), so a cycle means two files that each reach into the other.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A crate's module tree: module path (`a::b`, "" for the root) → file.
#[derive(Debug, Default)]
pub struct ModuleTree {
    /// Module path → the file that holds it.
    pub files: BTreeMap<String, PathBuf>,
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The source without comments (line comments and doc comments: intra-doc links are not uses).
fn code_of(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        let trimmed = line.trim_start();
        if trimmed.starts_with("//") {
            out.push('\n');
            continue;
        }
        // A trailing comment (not inside a string literal: a `//` after an even number of quotes).
        let mut cut = line.len();
        let mut quotes = 0;
        let bytes = line.as_bytes();
        for i in 0..bytes.len() {
            match bytes[i] {
                b'"' if i == 0 || bytes[i - 1] != b'\\' => quotes += 1,
                b'/' if quotes % 2 == 0 && bytes.get(i + 1) == Some(&b'/') => {
                    cut = i;
                    break;
                }
                _ => {}
            }
        }
        out.push_str(&line[..cut]);
        out.push('\n');
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// `mod name;` declarations (not inline `mod name { … }` bodies).
fn declared_modules(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in code.lines() {
        let mut words = line.split_whitespace().peekable();
        while let Some(w) = words.next() {
            if w == "mod" {
                if let Some(name) = words.next().and_then(|next| next.strip_suffix(';'))
                    && !name.is_empty()
                    && name.chars().all(is_ident)
                {
                    out.push(name.to_string());
                }
                break;
            }
            if !(w.starts_with("pub") || w.starts_with("#[")) {
                break;
            }
        }
    }
    out
}

impl ModuleTree {
    /// The tree under `root` (a crate root file).
    pub fn read(root: &Path) -> Self {
        let mut tree = ModuleTree::default();
        let dir = root.parent().map(Path::to_path_buf).unwrap_or_default();
        tree.walk(String::new(), root.to_path_buf(), dir);
        tree
    }

    fn walk(&mut self, module: String, file: PathBuf, children_dir: PathBuf) {
        let code = code_of(&read(&file));
        self.files.insert(module.clone(), file);
        for name in declared_modules(&code) {
            let flat = children_dir.join(format!("{name}.rs"));
            let nested = children_dir.join(&name).join("mod.rs");
            let (child, dir) = if flat.exists() {
                (flat, children_dir.join(&name))
            } else if nested.exists() {
                (nested, children_dir.join(&name))
            } else {
                panic!("{}: mod {name}; has no file", children_dir.display());
            };
            let path = if module.is_empty() { name } else { format!("{module}::{name}") };
            self.walk(path, child, dir);
        }
    }

    /// The module a path names: the longest prefix of `segments` that is a module.
    fn resolve(&self, segments: &[String]) -> Option<String> {
        (0..=segments.len()).rev().find_map(|n| {
            let path = segments[..n].join("::");
            self.files.contains_key(&path).then_some(path)
        })
    }

    /// Edges between module files: (from, to), neither inside the other.
    pub fn edges(&self) -> BTreeSet<(String, String)> {
        let mut edges = BTreeSet::new();
        for (module, file) in &self.files {
            let code = code_of(&read(file));
            for path in paths_in(&code, module) {
                let Some(to) = self.resolve(&path) else { continue };
                // A module reaching into itself or its own sub-modules is containment.
                if to == *module || module.is_empty() || to.starts_with(&format!("{module}::")) {
                    continue;
                }
                edges.insert((module.clone(), to));
            }
        }
        edges
    }

    /// Groups of module files that reach each other (strongly connected, more than one file).
    pub fn cycles(&self) -> Vec<Vec<String>> {
        let edges = self.edges();
        let nodes: Vec<&String> = self.files.keys().collect();
        let index: BTreeMap<&String, usize> =
            nodes.iter().enumerate().map(|(i, n)| (*n, i)).collect();
        let mut next = vec![Vec::new(); nodes.len()];
        for (a, b) in &edges {
            next[index[a]].push(index[b]);
        }
        // Reachability by DFS from each node (crates have at most a few dozen files).
        let reach: Vec<BTreeSet<usize>> = (0..nodes.len())
            .map(|s| {
                let mut seen = BTreeSet::new();
                let mut stack = vec![s];
                while let Some(n) = stack.pop() {
                    for &m in &next[n] {
                        if seen.insert(m) {
                            stack.push(m);
                        }
                    }
                }
                seen
            })
            .collect();
        let mut groups: BTreeSet<Vec<String>> = BTreeSet::new();
        for a in 0..nodes.len() {
            let group: Vec<String> = (0..nodes.len())
                .filter(|&b| b != a && reach[a].contains(&b) && reach[b].contains(&a))
                .chain(std::iter::once(a))
                .map(|i| nodes[i].clone())
                .collect::<BTreeSet<_>>()
                .into_iter()
                .collect();
            if group.len() > 1 {
                groups.insert(group);
            }
        }
        groups.into_iter().collect()
    }
}

/// Every `crate::…` and `super::…` path in `code`, as absolute module segments (groups in braces
/// expanded), for a file whose module is `module`.
fn paths_in(code: &str, module: &str) -> Vec<Vec<String>> {
    let here: Vec<String> =
        if module.is_empty() { vec![] } else { module.split("::").map(String::from).collect() };
    let chars: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let starts = |word: &str| {
            chars[i..].iter().take(word.len()).copied().eq(word.chars())
                && (i == 0 || !(is_ident(chars[i - 1]) || chars[i - 1] == ':'))
        };
        let base = if starts("crate::") {
            i += "crate::".len();
            Some(Vec::new())
        } else if starts("super::") {
            let mut up = here.clone();
            while chars[i..].iter().take(7).copied().eq("super::".chars()) {
                up.pop();
                i += 7;
            }
            Some(up)
        } else {
            None
        };
        match base {
            Some(base) => i = parse_tree(&chars, i, base, &mut out),
            None => i += 1,
        }
    }
    out
}

/// Parses `a::b::{c, d::e}` at `i` into paths prefixed by `base`; returns the index after it.
fn parse_tree(
    chars: &[char],
    mut i: usize,
    base: Vec<String>,
    out: &mut Vec<Vec<String>>,
) -> usize {
    let mut path = base;
    loop {
        if chars.get(i) == Some(&'{') {
            i += 1;
            loop {
                while chars.get(i).is_some_and(|c| c.is_whitespace() || *c == ',') {
                    i += 1;
                }
                match chars.get(i) {
                    Some('}') | None => return i + 1,
                    _ => i = parse_tree(chars, i, path.clone(), out),
                }
            }
        }
        let start = i;
        while chars.get(i).copied().is_some_and(is_ident) {
            i += 1;
        }
        if i == start {
            out.push(path);
            return i;
        }
        path.push(chars[start..i].iter().collect());
        if chars.get(i) == Some(&':') && chars.get(i + 1) == Some(&':') {
            i += 2;
        } else {
            out.push(path);
            return i;
        }
    }
}

/// The repository's root (this crate lives in `tests/`).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_default()
}

/// The workspace members, as written in the root `Cargo.toml`.
pub fn workspace_members() -> Vec<String> {
    let text = read(&repo_root().join("Cargo.toml"));
    let value: toml::Table = toml::from_str(&text).unwrap_or_else(|e| panic!("Cargo.toml: {e}"));
    value["workspace"]["members"]
        .as_array()
        .map(|a| a.iter().filter_map(|m| m.as_str().map(String::from)).collect())
        .unwrap_or_default()
}

/// Every crate root of a member: `src/lib.rs`, `src/main.rs`, `src/bin/*.rs`.
pub fn crate_roots(member: &Path) -> Vec<PathBuf> {
    let src = member.join("src");
    let mut roots: Vec<PathBuf> =
        ["lib.rs", "main.rs"].iter().map(|f| src.join(f)).filter(|p| p.exists()).collect();
    if let Ok(bins) = std::fs::read_dir(src.join("bin")) {
        let mut bins: Vec<PathBuf> = bins.flatten().map(|e| e.path()).collect();
        bins.sort();
        roots.extend(bins.into_iter().filter(|p| p.extension().is_some_and(|e| e == "rs")));
    }
    roots
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree_of(files: &[(&str, &str)]) -> (PathBuf, ModuleTree) {
        let dir = std::env::temp_dir().join(format!(
            "ms3l-layout-{}-{}",
            std::process::id(),
            files.len()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        for (name, text) in files {
            let path = dir.join(name);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, text).unwrap();
        }
        let tree = ModuleTree::read(&dir.join("lib.rs"));
        (dir, tree)
    }

    #[test]
    fn the_checker_finds_a_cycle_and_ignores_containment_and_comments() {
        let (dir, tree) = tree_of(&[
            ("lib.rs", "pub mod a;\npub mod b;\npub mod c;\nuse crate::a::X;\n"),
            ("a.rs", "use crate::{b::Y, c};\npub struct X;\n"),
            ("b.rs", "use super::a::X; // crate::c::Z in a comment\npub struct Y;\n"),
            ("c/mod.rs", "mod d;\npub use d::Z;\nfn f() -> crate::c::d::Z { d::Z }\n"),
            ("c/d.rs", "use super::*;\n/// [`crate::a::X`]\npub struct Z;\n"),
        ]);
        assert_eq!(tree.files.len(), 5, "{:?}", tree.files);
        let edges = tree.edges();
        assert!(edges.contains(&("a".into(), "b".into())));
        assert!(edges.contains(&("a".into(), "c".into())));
        assert!(edges.contains(&("b".into(), "a".into())));
        assert!(edges.contains(&("c::d".into(), "c".into())), "child to parent counts");
        assert!(!edges.contains(&("c".into(), "c::d".into())), "parent to child is containment");
        assert!(!edges.contains(&("c::d".into(), "a".into())), "a doc link is not a use");
        assert_eq!(tree.cycles(), vec![vec!["a".to_string(), "b".to_string()]]);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn no_crate_has_a_file_cycle() {
        let root = repo_root();
        let mut found = Vec::new();
        let mut files = 0;
        for member in workspace_members() {
            for crate_root in crate_roots(&root.join(&member)) {
                let tree = ModuleTree::read(&crate_root);
                files += tree.files.len();
                for cycle in tree.cycles() {
                    found.push(format!("{}: {}", crate_root.display(), cycle.join(" ↔ ")));
                }
            }
        }
        assert!(files > 100, "the walk found only {files} files");
        assert!(found.is_empty(), "module cycles:\n{}", found.join("\n"));
    }

    #[test]
    fn the_architecture_names_every_topic_and_every_member() {
        let root = repo_root();
        let doc = read(&root.join("ARCHITECTURE.md"));
        let mut missing: Vec<String> = crate::all_topics()
            .iter()
            .map(|t| t.name.to_string())
            .filter(|name| !doc.contains(&format!("`{name}`")))
            .map(|name| format!("topic `{name}`"))
            .collect();
        let members = workspace_members();
        assert!(members.len() > 10, "members: {members:?}");
        missing.extend(
            members
                .iter()
                .filter(|m| !doc.contains(&format!("`{m}`")) && !doc.contains(&format!("`{m}/`")))
                .map(|m| format!("member `{m}`")),
        );
        assert!(missing.is_empty(), "ARCHITECTURE.md does not name: {}", missing.join(", "));
    }

    #[test]
    fn the_readme_layout_table_matches_the_tree() {
        let root = repo_root();
        let readme = read(&root.join("README.md"));
        let section = readme
            .split("\n## Layout\n")
            .nth(1)
            .and_then(|rest| rest.split("\n## ").next())
            .unwrap_or_else(|| panic!("README.md has no `## Layout` section"));
        // The first cell of each table row: `path/`.
        let paths: Vec<&str> = section
            .lines()
            .filter_map(|l| l.strip_prefix("| `"))
            .filter_map(|l| l.split('`').next())
            .collect();
        assert!(paths.len() > 10, "layout rows: {paths:?}");
        for path in &paths {
            let dir = path.trim_end_matches('/');
            let exists = match dir.strip_suffix("/*") {
                Some(parent) => root.join(parent).is_dir(),
                None => root.join(dir).is_dir(),
            };
            assert!(exists, "README layout row `{path}` names no folder in the tree");
        }
        for member in workspace_members() {
            let listed = paths.iter().any(|p| {
                let p = p.trim_end_matches('/');
                p == member
                    || p.strip_suffix("/*").is_some_and(|parent| {
                        member.starts_with(&format!("{parent}/"))
                            && section.contains(member.rsplit('/').next().unwrap_or(&member))
                    })
            });
            assert!(listed, "README layout table does not name member `{member}`");
        }
    }
}
