//! The guide's commands run as written: every fenced block of README.md and docs/*.md whose
//! info string is `sh tested` (bash, `set -euo pipefail`) or `python tested` (the project
//! virtualenv's Python), in order, each page in a fresh working folder of its own, with the
//! binary under test as `mbrl` on the `PATH`, `MBRL_REFERENCE_DATA` set, and the repository's
//! `sweeps/` beside them. A block that fails names its page and line.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common;

/// The tested blocks of a page: (language, first line number, text).
fn tested_blocks(page: &str) -> Vec<(String, usize, String)> {
    let mut blocks = vec![];
    let mut open: Option<(String, usize, String)> = None;
    for (i, line) in page.lines().enumerate() {
        match open.take() {
            None => {
                let info = line.trim_start().strip_prefix("```").map(str::trim);
                if let Some((lang, "tested")) = info.and_then(|i| i.split_once(' ')) {
                    open = Some((lang.to_string(), i + 2, String::new()));
                }
            }
            Some(block) if line.trim_start().starts_with("```") => blocks.push(block),
            Some((lang, at, mut text)) => {
                text.push_str(line);
                text.push('\n');
                open = Some((lang, at, text));
            }
        }
    }
    assert!(open.is_none(), "an unclosed tested block");
    blocks
}

fn pages() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

#[test]
fn the_guides_tested_blocks_run_as_written() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_mbrl")).parent().unwrap();
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let python = std::env::var("MBRL_PYTHON").expect("MBRL_PYTHON is not set: run `make test`");
    let mut ran = 0;
    for page in pages() {
        let blocks = tested_blocks(&std::fs::read_to_string(&page).unwrap());
        if blocks.is_empty() {
            continue;
        }
        let dir = common::tmp();
        std::os::unix::fs::symlink(root.join("sweeps"), dir.path().join("sweeps")).unwrap();
        for (lang, line, text) in blocks {
            let mut command = match lang.as_str() {
                "sh" => {
                    let mut c = Command::new("bash");
                    c.arg("-c").arg(format!("set -euo pipefail\n{text}"));
                    c
                }
                "python" => {
                    let mut c = Command::new(&python);
                    c.arg("-c").arg(&text);
                    c
                }
                other => panic!("{}:{line}: no runner for `{other} tested`", page.display()),
            };
            let out = command
                .current_dir(dir.path())
                .env("PATH", &path)
                .env("MBRL_REFERENCE_DATA", common::reference_data())
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}:{line}: the block failed ({}):\n{text}\n--- stdout:\n{}\n--- stderr:\n{}",
                page.display(),
                out.status,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
            ran += 1;
        }
    }
    // The README's tour alone has a block per stage; a parser that found none would pass.
    assert!(ran >= 7, "only {ran} tested blocks found");
}

#[test]
fn tested_blocks_are_found_with_their_lines() {
    let page = "intro\n```sh tested\na\nb\n```\n```sh\nnot run\n```\n```python tested\nc\n```\n";
    assert_eq!(
        tested_blocks(page),
        vec![
            ("sh".to_string(), 3, "a\nb\n".to_string()),
            ("python".to_string(), 10, "c\n".to_string()),
        ]
    );
}

/// Every relative link of the guide (README.md, docs/*.md) outside code blocks names a file
/// or folder that exists, so that moving a page or a file cannot leave the guide pointing
/// nowhere.
#[test]
fn the_guides_links_resolve() {
    let mut checked = 0;
    let mut broken = vec![];
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        let mut in_code = false;
        for line in text.lines() {
            if line.trim_start().starts_with("```") {
                in_code = !in_code;
                continue;
            }
            if in_code {
                continue;
            }
            let mut rest = line;
            while let Some(at) = rest.find("](") {
                rest = &rest[at + 2..];
                let Some(end) = rest.find(')') else { break };
                let target = &rest[..end];
                rest = &rest[end..];
                if target.contains("://") || target.starts_with("mailto:") || target.contains(' ') {
                    continue;
                }
                let path = target.split('#').next().unwrap_or_default();
                if path.is_empty() {
                    continue;
                }
                checked += 1;
                if !page.parent().unwrap().join(path).exists() {
                    broken.push(format!("{}: {target}", page.display()));
                }
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
    assert!(checked >= 30, "only {checked} links found");
}
