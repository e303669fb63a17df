//! The repository is self-contained: a fresh clone has everything its files point at.
//!
//! Two checks over the tracked files (`git ls-files`; a walk of the tree when there is no
//! git checkout):
//!
//! - every relative link of a Markdown file — `[text](path)`, `[label]: path`, and a
//!   backticked path such as `docs/reference.md` or `../table1/` outside code blocks —
//!   names a file or directory that the repository tracks;
//! - no file names a path above the repository root: neither the old sibling spec
//!   directory, nor the absolute scratch root of the machines this was developed on, nor
//!   a relative path whose `..` segments climb out of the root from the file's directory.
//!
//! Failures name `file:line` and the path.

// An unreadable tree or a failed `git` should panic with its cause.
#![allow(clippy::expect_used)]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root: this crate lives in `tests/`.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// Tracked files, as `/`-separated paths relative to the root.
fn tracked_files(root: &Path) -> Vec<String> {
    let git = Command::new("git")
        .args(["ls-files", "-z"])
        .current_dir(root)
        .output();
    match git {
        Ok(out) if out.status.success() => String::from_utf8(out.stdout)
            .expect("git paths are UTF-8")
            .split('\0')
            .filter(|p| !p.is_empty())
            // A file deleted in the work tree but not yet from the index is gone.
            .filter(|p| root.join(p).is_file())
            .map(str::to_owned)
            .collect(),
        _ => {
            let mut files = Vec::new();
            walk(root, root, &mut files);
            files
        }
    }
}

/// Every file under `dir`, leaving out build output and version-control data.
fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
    for entry in std::fs::read_dir(dir).expect("readable directory") {
        let path = entry.expect("directory entry").path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            if name != ".git" && name != "target" {
                walk(root, &path, out);
            }
        } else if let Ok(relative) = path.strip_prefix(root) {
            out.push(relative.to_string_lossy().replace('\\', "/"));
        }
    }
}

/// The tracked files and every directory that holds one ("" is the root).
struct Tree {
    files: BTreeSet<String>,
    dirs: BTreeSet<String>,
}

impl Tree {
    fn new(files: &[String]) -> Self {
        let mut dirs = BTreeSet::from([String::new()]);
        for file in files {
            let mut dir = file.as_str();
            while let Some((parent, _)) = dir.rsplit_once('/') {
                dirs.insert(parent.to_owned());
                dir = parent;
            }
        }
        Tree {
            files: files.iter().cloned().collect(),
            dirs,
        }
    }

    fn contains(&self, path: &str) -> bool {
        let path = path.trim_end_matches('/');
        self.files.contains(path) || self.dirs.contains(path)
    }

    /// Top-level directories: a backticked `client/...` is a path from the root.
    fn top_level_dir(&self, name: &str) -> bool {
        !name.is_empty() && !name.contains('/') && self.dirs.contains(name)
    }
}

/// The directory of a repository path ("" for a file at the root).
fn parent(path: &str) -> &str {
    path.rsplit_once('/').map_or("", |(dir, _)| dir)
}

/// `relative` taken from directory `base`, lexically normalised; `None` when its `..`
/// segments climb above the root.
fn resolve(base: &str, relative: &str) -> Option<String> {
    let mut parts: Vec<&str> = base.split('/').filter(|s| !s.is_empty()).collect();
    for segment in relative.split('/') {
        match segment {
            "" | "." => {}
            ".." => {
                parts.pop()?;
            }
            s => parts.push(s),
        }
    }
    Some(parts.join("/"))
}

/// A link's target without its `#fragment`, `?query`, `::item` (a Rust test or function
/// in the file) or trailing `:line[-line]`.
fn strip_suffixes(target: &str) -> &str {
    let target = target.split(['#', '?']).next().unwrap_or("");
    let target = target.split("::").next().unwrap_or("");
    match target.rsplit_once(':') {
        Some((path, line))
            if !line.is_empty() && line.chars().all(|c| c.is_ascii_digit() || c == '-') =>
        {
            path
        }
        _ => target,
    }
}

/// Targets that are not repository paths.
fn external(target: &str) -> bool {
    target.is_empty()
        || target.starts_with('#')
        || target.contains("://")
        || target.starts_with("mailto:")
        || target.starts_with("data:")
}

/// The targets of `[text](target)` and `![alt](target)` on one line.
fn inline_links(line: &str) -> Vec<&str> {
    let mut targets = Vec::new();
    let mut rest = line;
    while let Some(at) = rest.find("](") {
        let after = &rest[at + 2..];
        // Up to the `)` that closes the link, allowing balanced parentheses inside.
        let mut depth = 0usize;
        let mut end = None;
        for (i, c) in after.char_indices() {
            match c {
                '(' => depth += 1,
                ')' if depth == 0 => {
                    end = Some(i);
                    break;
                }
                ')' => depth -= 1,
                _ => {}
            }
        }
        let Some(end) = end else { break };
        let inner = after[..end].trim();
        // `<path with spaces>` or `path "title"`.
        let target = match inner.strip_prefix('<') {
            Some(quoted) => quoted.split('>').next().unwrap_or(""),
            None => inner.split_whitespace().next().unwrap_or(""),
        };
        targets.push(target);
        rest = &after[end..];
    }
    targets
}

/// The target of a reference definition `[label]: target`.
fn reference_definition(line: &str) -> Option<&str> {
    let line = line.trim_start();
    let rest = line.strip_prefix('[')?;
    let (label, after) = rest.split_once("]:")?;
    if label.is_empty() || label.starts_with('^') {
        return None; // a footnote
    }
    after.split_whitespace().next()
}

/// Backticked spans of one line (outside code blocks).
fn code_spans(line: &str) -> Vec<&str> {
    let mut spans = Vec::new();
    let mut parts = line.split('`');
    parts.next(); // before the first backtick
    while let (Some(inside), Some(_)) = (parts.next(), parts.next()) {
        spans.push(inside);
    }
    spans
}

/// Characters a path in a code span is made of: anything else (spaces, globs, braces,
/// `$`, `=`, quotes) makes the span a command, a pattern or prose, not one path.
fn path_like(span: &str) -> bool {
    !span.is_empty()
        && span.contains('/')
        && span
            .chars()
            .all(|c| c.is_alphanumeric() || "._-/+@:#~".contains(c))
}

/// Where a code span points, if it looks like a relative link: `./x` and `../x` from the
/// file's directory, `dir/x` with a top-level `dir` from the root (or from the file's
/// directory, where docs name their neighbours). Other spans are not checked: `text/html`
/// or `m/s` are not paths.
fn span_candidates(tree: &Tree, dir: &str, span: &str) -> Option<Vec<Option<String>>> {
    if !path_like(span) || span.starts_with('/') || external(span) {
        return None;
    }
    let path = strip_suffixes(span);
    if let Some(name) = path.strip_prefix("./")
        && !name.contains(['/', '.'])
    {
        return None; // `./registry-data`: a name in the working directory, a value
    }
    if path.starts_with("./") || path.starts_with("../") {
        return Some(vec![resolve(dir, path)]);
    }
    let first = path.split('/').next().unwrap_or("");
    tree.top_level_dir(first)
        .then(|| vec![resolve("", path), resolve(dir, path)])
}

/// Relative Markdown links and backticked paths that name nothing the repository tracks.
fn broken_links(tree: &Tree, file: &str, text: &str) -> Vec<String> {
    let dir = parent(file);
    let mut problems = Vec::new();
    let mut fence: Option<&str> = None;
    for (n, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        for marker in ["```", "~~~"] {
            if trimmed.starts_with(marker) {
                fence = match fence {
                    None => Some(marker),
                    Some(open) if open == marker => None,
                    open => open,
                };
            }
        }
        if fence.is_some() || trimmed.starts_with("```") || trimmed.starts_with("~~~") {
            continue;
        }
        let at = format!("{file}:{}", n + 1);
        let links = inline_links(line)
            .into_iter()
            .chain(reference_definition(line));
        for target in links {
            if external(target) {
                continue;
            }
            let path = strip_suffixes(target).replace("%20", " ");
            let resolved = match path.strip_prefix('/') {
                Some(from_root) => resolve("", from_root),
                None => resolve(dir, &path),
            };
            match resolved {
                None => problems.push(format!("{at}: link `{target}` leaves the repository")),
                Some(p) if !tree.contains(&p) => problems.push(format!(
                    "{at}: link `{target}` names nothing in the repository ({p})"
                )),
                Some(_) => {}
            }
        }
        // Backticked paths (a link's text may be one too: it is checked the same way).
        for span in code_spans(line) {
            let Some(candidates) = span_candidates(tree, dir, span) else {
                continue;
            };
            if candidates.iter().any(Option::is_none) && candidates.len() == 1 {
                problems.push(format!("{at}: path `{span}` leaves the repository"));
            } else if !candidates.iter().flatten().any(|p| tree.contains(p)) {
                problems.push(format!(
                    "{at}: path `{span}` names nothing in the repository"
                ));
            }
        }
    }
    problems
}

/// Characters that can be part of a path in running text or code.
fn path_char(c: char) -> bool {
    c.is_alphanumeric() || "._-/+@~%".contains(c)
}

/// Paths in one line of `file` that reach above the repository root.
fn escapes(file: &str, line: &str) -> Vec<String> {
    // Spelled in pieces so that this file does not match its own patterns.
    let sibling_spec = ["..", "/shared"].concat();
    let scratch_root = ["/wo", "rk/"].concat();
    let mut found = Vec::new();
    if line.contains(&sibling_spec) {
        found.push(format!(
            "`{sibling_spec}` (a directory beside the repository)"
        ));
    }
    if line.contains(&scratch_root) {
        found.push(format!(
            "`{scratch_root}` (an absolute path outside the repository)"
        ));
    }
    let dir = parent(file);
    let chars: Vec<(usize, char)> = line.char_indices().collect();
    let mut i = 0;
    while i < chars.len() {
        let (start, c) = chars[i];
        let previous = i.checked_sub(1).map(|j| chars[j].1);
        let at_boundary = previous.is_none_or(|p| !path_char(p) && p != ')');
        // `$(dirname "$0")/../x`: the script's own directory, then a relative path.
        let after_dirname = previous == Some(')') && line[start..].starts_with("/..");
        if !(path_char(c) && at_boundary || after_dirname) {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < chars.len() && path_char(chars[j].1) {
            j += 1;
        }
        let end = chars.get(j).map_or(line.len(), |&(k, _)| k);
        let token = &line[start..end];
        let relative = if after_dirname { &token[1..] } else { token };
        let climbs = relative.split('/').any(|s| s == "..");
        if climbs && !relative.starts_with('/') && resolve(dir, relative).is_none() {
            found.push(format!("`{token}` (climbs above the repository root)"));
        }
        i = j.max(i + 1);
    }
    found
}

fn text_files(root: &Path, files: &[String]) -> Vec<(String, String)> {
    files
        .iter()
        .filter_map(|f| {
            let bytes = std::fs::read(root.join(f)).ok()?;
            let text = String::from_utf8(bytes).ok()?; // binary files are not read
            Some((f.clone(), text))
        })
        .collect()
}

fn report(what: &str, problems: &[String]) {
    assert!(
        problems.is_empty(),
        "{} {what}:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

#[test]
fn markdown_links_resolve_inside_the_repository() {
    let root = root();
    let files = tracked_files(&root);
    let tree = Tree::new(&files);
    let markdown: Vec<_> = text_files(&root, &files)
        .into_iter()
        .filter(|(f, _)| f.ends_with(".md"))
        .collect();
    assert!(markdown.len() > 5, "too few Markdown files: {markdown:?}");
    let problems: Vec<String> = markdown
        .iter()
        .flat_map(|(file, text)| broken_links(&tree, file, text))
        .collect();
    report("broken relative links in Markdown files", &problems);
}

#[test]
fn no_file_names_a_path_outside_the_repository() {
    let root = root();
    let files = tracked_files(&root);
    assert!(files.len() > 50, "too few files: {}", files.len());
    let mut problems = Vec::new();
    for (file, text) in text_files(&root, &files) {
        for (n, line) in text.lines().enumerate() {
            for what in escapes(&file, line) {
                problems.push(format!("{file}:{}: {what}", n + 1));
            }
        }
    }
    report("paths outside the repository", &problems);
}

#[test]
fn the_checks_catch_what_they_are_for() {
    let tree = Tree::new(&["docs/a.md".into(), "docs/results/x/b.txt".into()]);
    // Links: relative to the file, fragments stripped, external ones ignored.
    let ok = "[a](a.md#part) [b](results/x/b.txt) [w](https://example.com/x) [t](#top) `docs/a.md`";
    assert_eq!(broken_links(&tree, "docs/a.md", ok), Vec::<String>::new());
    let bad = "see [gone](gone.md) and `docs/missing.md`\n```\n`docs/in-a-fence.md`\n```\n";
    let problems = broken_links(&tree, "docs/a.md", bad);
    assert_eq!(problems.len(), 2, "{problems:?}");
    assert!(
        problems[0].starts_with("docs/a.md:1: link `gone.md`"),
        "{problems:?}"
    );
    assert!(problems[1].contains("`docs/missing.md`"), "{problems:?}");
    let up = "[up](../../outside.md) `../../x/`";
    assert_eq!(broken_links(&tree, "docs/a.md", up).len(), 2);
    // Paths: climbing above the root from the file's directory, and the two literals.
    assert!(
        escapes(
            "docs/results/x/b.txt",
            &format!("cp {}Cargo.toml .", "../".repeat(3))
        )
        .is_empty()
    );
    assert!(escapes("a/b.rs", r#"include_str!("../README.md")"#).is_empty());
    assert_eq!(escapes("a/b.sh", r#"cd "$(dirname "$0")/../..""#).len(), 1);
    assert_eq!(escapes("README.md", "read `../elsewhere/x.md`").len(), 1);
    assert!(escapes("a/b.rs", "let r = &x[..]; (1..=n)").is_empty());
    let spec = ["..", "/shared", "/x"].concat();
    assert_eq!(escapes("a/b/c.md", &spec).len(), 1);
}
