//! The commands README.md and `docs/*.md` show keep working.
//!
//! - A fenced shell block (`sh`, `bash`, `shell`, `console`) whose preceding
//!   line is exactly `<!-- doc-test -->` is run: each command line in turn,
//!   in one fresh directory per block, each bounded by [`COMMAND_TIMEOUT`]
//!   and expected to exit 0. Blank lines and `#` comments are skipped, a
//!   trailing `\` continues a line, and in a `console` block only `$ `
//!   lines are commands. A line `sprout …` runs the built `sprout` with its
//!   words split shell-like (quotes and backslashes; a line with shell
//!   operators such as `|` or `>` goes through `sh -c` instead); any other
//!   line runs through `sh -c` with the built binaries first on `PATH`, so
//!   `sprout` and `sprout-plant` name the binaries under test there too.
//!   Each command starts a process group of its own; when the block ends
//!   (or fails), every group is killed, so a command a block leaves running
//!   in the background (`… &`) goes with it.
//! - Every `sprout <word>` line of any fenced shell block names a
//!   subcommand that exists: `sprout <word> --help` exits 0.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::support::{Guard, SPROUT, tmp};

/// The bound on one documented command.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(60);

/// The line that marks the next fenced block as one to run.
const MARKER: &str = "<!-- doc-test -->";

const SHELL_LANGUAGES: &[&str] = &["sh", "bash", "shell", "console"];

/// One fenced block of a Markdown file.
struct Block {
    file: String,
    /// The 1-based line of the opening fence.
    line: usize,
    language: String,
    marked: bool,
    /// (1-based line, command) with continuations joined, prompts,
    /// comments and blank lines gone.
    commands: Vec<(usize, String)>,
}

/// README.md and every `docs/*.md`, as (path relative to the repo, text).
fn doc_files() -> Vec<(String, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut paths = vec![root.join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    paths.extend(docs);
    paths
        .into_iter()
        .map(|p| {
            let text =
                std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            let name = p.strip_prefix(root).unwrap().display().to_string();
            (name, text)
        })
        .collect()
}

/// Every fenced block of `text`.
fn blocks(file: &str, text: &str) -> Vec<Block> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let Some(language) = lines[i].trim_start().strip_prefix("```") else {
            i += 1;
            continue;
        };
        let language = language.trim().to_string();
        let marked = i > 0 && lines[i - 1].trim_end() == MARKER;
        let start = i;
        let mut body = Vec::new();
        i += 1;
        while i < lines.len() && !lines[i].trim_start().starts_with("```") {
            body.push((i + 1, lines[i]));
            i += 1;
        }
        i += 1;
        let commands = commands(&language, &body);
        out.push(Block {
            file: file.to_string(),
            line: start + 1,
            language,
            marked,
            commands,
        });
    }
    out
}

/// The command lines of a block's `body` (1-based line numbers).
fn commands(language: &str, body: &[(usize, &str)]) -> Vec<(usize, String)> {
    let mut out: Vec<(usize, String)> = Vec::new();
    let mut pending: Option<(usize, String)> = None;
    for &(n, raw) in body {
        let line = raw.trim();
        let (n, line) = match pending.take() {
            Some((n0, head)) => (n0, format!("{head} {line}")),
            None => {
                let line = if language == "console" {
                    match line.strip_prefix("$ ") {
                        Some(rest) => rest.trim(),
                        None => continue,
                    }
                } else {
                    line
                };
                if line.is_empty() || line.starts_with('#') {
                    continue;
                }
                (n, line.to_string())
            }
        };
        match line.strip_suffix('\\') {
            Some(head) => pending = Some((n, head.trim_end().to_string())),
            None => out.push((n, line)),
        }
    }
    out.extend(pending);
    out
}

/// `line` split into words as a POSIX shell would for simple commands
/// (single and double quotes, backslash escapes); `None` when it holds an
/// unquoted shell operator or expansion, which only a shell can run.
fn split_words(line: &str) -> Option<Vec<String>> {
    let mut words = Vec::new();
    let mut word: Option<String> = None;
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        match c {
            ' ' | '\t' => words.extend(word.take()),
            '\'' => {
                let w = word.get_or_insert_with(String::new);
                loop {
                    match chars.next()? {
                        '\'' => break,
                        c => w.push(c),
                    }
                }
            }
            '"' => {
                let w = word.get_or_insert_with(String::new);
                loop {
                    match chars.next()? {
                        '"' => break,
                        '\\' => w.push(chars.next()?),
                        '$' | '`' => return None,
                        c => w.push(c),
                    }
                }
            }
            '\\' => word.get_or_insert_with(String::new).push(chars.next()?),
            '|' | '&' | ';' | '<' | '>' | '(' | ')' | '$' | '`' | '*' | '?' | '~' => return None,
            c => word.get_or_insert_with(String::new).push(c),
        }
    }
    words.extend(word);
    Some(words)
}

/// The command that runs `line` in `dir`.
fn command_for(line: &str, dir: &Path) -> Command {
    let bin_dir = Path::new(SPROUT).parent().unwrap();
    let path = match std::env::var_os("PATH") {
        Some(p) => {
            let mut dirs = vec![bin_dir.to_path_buf()];
            dirs.extend(std::env::split_paths(&p));
            std::env::join_paths(dirs).unwrap()
        }
        None => bin_dir.as_os_str().to_owned(),
    };
    let words = line
        .starts_with("sprout ")
        .then(|| split_words(line))
        .flatten();
    let mut cmd = match words {
        Some(words) => {
            let mut c = Command::new(SPROUT);
            c.args(&words[1..]);
            c
        }
        None => {
            let mut c = Command::new("sh");
            c.args(["-c", line]);
            c
        }
    };
    cmd.current_dir(dir).env("PATH", path).process_group(0);
    cmd
}

/// The process groups of a block's commands, killed on drop.
struct Groups(Vec<i32>);

impl Drop for Groups {
    fn drop(&mut self) {
        for &pgid in &self.0 {
            // The group may be gone already (ESRCH): nothing to do then.
            unsafe {
                libc::kill(-pgid, libc::SIGKILL);
            }
        }
    }
}

/// Run `line` in `work` (its output files go to `logs`, its process group
/// joins `groups`); panics naming the file, the line and the command unless
/// it exits 0 within the bound.
fn run_documented(file: &str, n: usize, line: &str, work: &Path, logs: &Path, groups: &mut Groups) {
    let mut guard = Guard::spawn("doc-command", &mut command_for(line, work), logs);
    groups.0.push(guard.id() as i32);
    let status = guard.wait(COMMAND_TIMEOUT);
    let output = format!(
        "stdout:\n{}\nstderr:\n{}",
        guard.stdout_text(),
        guard.stderr_text()
    );
    match status {
        Some(s) if s.success() => {}
        Some(s) => panic!("{file}:{n}: `{line}` exited with {s}\n{output}"),
        None => panic!("{file}:{n}: `{line}` did not finish within {COMMAND_TIMEOUT:?}\n{output}"),
    }
}

#[test]
fn marked_doc_blocks_run() {
    let (mut ran_blocks, mut ran_commands) = (0, 0);
    for (file, text) in doc_files() {
        for block in blocks(&file, &text).into_iter().filter(|b| b.marked) {
            assert!(
                SHELL_LANGUAGES.contains(&block.language.as_str()),
                "{}:{}: {MARKER} marks a `{}` block, not a shell block",
                block.file,
                block.line,
                block.language
            );
            let dir = tmp("doc-block");
            let work = dir.join("work");
            std::fs::create_dir(&work).unwrap();
            let mut groups = Groups(Vec::new());
            for (n, line) in &block.commands {
                run_documented(&block.file, *n, line, &work, &dir, &mut groups);
                ran_commands += 1;
            }
            ran_blocks += 1;
        }
    }
    println!("doc commands: {ran_blocks} marked blocks, {ran_commands} commands ran");
}

#[test]
fn documented_subcommands_exist() {
    let mut checked: Vec<String> = Vec::new();
    for (file, text) in doc_files() {
        let shell = blocks(&file, &text)
            .into_iter()
            .filter(|b| SHELL_LANGUAGES.contains(&b.language.as_str()));
        for block in shell {
            for (n, line) in &block.commands {
                let Some(word) = line
                    .strip_prefix("sprout ")
                    .and_then(|rest| rest.split_whitespace().next())
                else {
                    continue;
                };
                if word.starts_with('-') || checked.iter().any(|w| w == word) {
                    continue;
                }
                let out = Command::new(SPROUT)
                    .args([word, "--help"])
                    .output()
                    .expect("run sprout");
                assert!(
                    out.status.success(),
                    "{file}:{n}: `{line}`: `sprout {word} --help` exited with {}\n{}",
                    out.status,
                    String::from_utf8_lossy(&out.stderr)
                );
                checked.push(word.to_string());
            }
        }
    }
    println!(
        "documented subcommands: {} checked ({})",
        checked.len(),
        checked.join(", ")
    );
}

#[test]
fn doc_blocks_are_parsed_like_a_shell_reads_them() {
    let md = "text\n<!-- doc-test -->\n```console\n$ sprout sim tracking \\\n    --out 'a b'\noutput line\n$ # a comment\n\n```\n```sh\nsprout list\n```\n";
    let b = blocks("x.md", md);
    assert_eq!(b.len(), 2);
    assert!(b[0].marked && !b[1].marked);
    assert_eq!(
        b[0].commands,
        vec![(4, "sprout sim tracking --out 'a b'".to_string())]
    );
    assert_eq!(b[1].commands, vec![(11, "sprout list".to_string())]);
    assert_eq!(
        split_words("sprout sim tracking --out 'a b' \"c\\\"d\" e\\ f"),
        Some(
            ["sprout", "sim", "tracking", "--out", "a b", "c\"d", "e f"]
                .map(String::from)
                .to_vec()
        )
    );
    assert_eq!(split_words("sprout sim tracking > out.txt"), None);
    assert_eq!(split_words("sprout 'unterminated"), None);
}
