//! The shell commands of a Markdown document, as argument vectors: what the tests that keep the
//! READMEs' commands working run through the tools' own parsers (and, for the cheap ones, end to
//! end).
//!
//! A command is a line of a fenced code block whose info string is empty, `sh`, `bash` or
//! `shell` (blocks marked `text`, `toml`, `json`, `rust`... are not commands). Lines ending in
//! `\` continue on the next line; a `#` after a space starts a comment; words split as a POSIX
//! shell splits them (single and double quotes, backslash escapes outside single quotes). A word
//! written `[--flag]` or `[--flag VALUE]` (the README's notation for an optional flag) is kept
//! without its brackets, so the optional form is checked too.

/// One command of a document.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DocCommand {
    /// 1-based line of the document where the command starts.
    pub line: usize,
    /// The words, program first.
    pub argv: Vec<String>,
}

/// Every command of `markdown` whose first words are `program` (e.g. `["ndt"]` or
/// `["cargo", "xtask"]`), in document order. A line that does not split (an unclosed quote) is
/// an error naming the line.
///
/// ```
/// let md = "Run:\n\n```\nndt cells a.pcd \\\n    -o b.bin   # one cloud\n```\n";
/// let cmds = ndt_app::doc_commands::commands(md, &["ndt"])?;
/// assert_eq!(cmds[0].line, 4);
/// assert_eq!(cmds[0].argv, ["ndt", "cells", "a.pcd", "-o", "b.bin"]);
/// # Ok::<(), String>(())
/// ```
pub fn commands(markdown: &str, program: &[&str]) -> Result<Vec<DocCommand>, String> {
    let mut out = Vec::new();
    let mut fence: Option<bool> = None; // inside a block: whether it holds commands
    let mut pending: Option<(usize, String)> = None;
    for (i, raw) in markdown.lines().enumerate() {
        let trimmed = raw.trim();
        if let Some(info) = trimmed.strip_prefix("```") {
            fence = match fence {
                None => Some(matches!(info.trim(), "" | "sh" | "bash" | "shell")),
                Some(_) => None,
            };
            pending = None;
            continue;
        }
        if fence != Some(true) {
            continue;
        }
        let (line, mut text) = match pending.take() {
            Some((line, text)) => (line, text + " "),
            None => (i + 1, String::new()),
        };
        let body = trimmed;
        if let Some(cont) = body.strip_suffix('\\') {
            text.push_str(cont);
            pending = Some((line, text));
            continue;
        }
        text.push_str(body);
        let argv = split_words(&text).map_err(|e| format!("line {line}: {e}"))?;
        if argv.len() >= program.len() && argv.iter().zip(program).all(|(a, p)| a == p) {
            out.push(DocCommand { line, argv });
        }
    }
    Ok(out)
}

/// Runs `parse` on every command of `program` in `docs` (`(path, markdown)` pairs) and returns
/// how many it checked, or the first failure as `path:line: \`command\` does not parse: why`.
/// `parse` gets the words after `program` (`["demo"]` for `cargo xtask demo`), a binary's
/// `argv[1..]`.
pub fn check_commands(
    docs: &[(&str, &str)],
    program: &[&str],
    mut parse: impl FnMut(&[String]) -> Result<(), String>,
) -> Result<usize, String> {
    let mut checked = 0;
    for (path, text) in docs {
        for cmd in commands(text, program).map_err(|e| format!("{path}: {e}"))? {
            let args = &cmd.argv[program.len()..];
            parse(args).map_err(|err| {
                format!(
                    "{path}:{}: `{}` does not parse: {err}",
                    cmd.line,
                    cmd.argv.join(" ")
                )
            })?;
            checked += 1;
        }
    }
    Ok(checked)
}

/// Splits a command line into words (see the module doc); a comment ends it.
fn split_words(text: &str) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut word: Option<String> = None;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '#' if word.is_none() => break,
            c if c.is_whitespace() => {
                if let Some(w) = word.take() {
                    words.push(w);
                }
            }
            '\'' => {
                let w = word.get_or_insert_with(String::new);
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => w.push(c),
                        None => return Err("unclosed single quote".into()),
                    }
                }
            }
            '"' => {
                let w = word.get_or_insert_with(String::new);
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(c) => w.push(c),
                            None => return Err("unclosed double quote".into()),
                        },
                        Some(c) => w.push(c),
                        None => return Err("unclosed double quote".into()),
                    }
                }
            }
            '\\' => {
                if let Some(c) = chars.next() {
                    word.get_or_insert_with(String::new).push(c);
                }
            }
            c => word.get_or_insert_with(String::new).push(c),
        }
    }
    if let Some(w) = word {
        words.push(w);
    }
    // `[--flag VALUE]` may span words: the brackets go, from `[-` to the next `]`.
    let mut open = false;
    Ok(words
        .into_iter()
        .map(|w| {
            let mut w = match w.strip_prefix('[') {
                Some(rest) if !open && rest.starts_with('-') => {
                    open = true;
                    rest.to_string()
                }
                _ => w,
            };
            if open && w.ends_with(']') {
                open = false;
                w.pop();
            }
            w
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::{DocCommand, commands, split_words};

    #[test]
    fn words_split_as_a_shell_splits_them() -> Result<(), String> {
        let words = |s: &str| split_words(s);
        assert_eq!(words("a  b\tc")?, ["a", "b", "c"]);
        assert_eq!(
            words(r#"x --sampler '{"n_cells":1000, "r":0.1}' y"#)?,
            ["x", "--sampler", r#"{"n_cells":1000, "r":0.1}"#, "y"]
        );
        assert_eq!(words(r#"a "b \"c\" d" e\ f"#)?, ["a", r#"b "c" d"#, "e f"]);
        assert_eq!(words("a b   # comment 'x")?, ["a", "b"]);
        assert_eq!(words("a#b")?, ["a#b"]);
        assert_eq!(
            words("t --out r [--resume]")?,
            ["t", "--out", "r", "--resume"]
        );
        assert_eq!(words("t [--top-k 5]")?, ["t", "--top-k", "5"]);
        assert_eq!(words("t a[0] [x]")?, ["t", "a[0]", "[x]"]);
        assert!(words("a 'b").is_err());
        assert!(words("a \"b").is_err());
        Ok(())
    }

    #[test]
    fn only_command_blocks_and_the_program_asked_for() -> Result<(), String> {
        let md = "\
text ndt cells not-in-a-block
```
ndt cells a \\
    --output b/   # two lines
cargo xtask demo
```

```text
ndt cells shown-as-output
```

```toml
ndt = 1
```

```sh
ndt describe --weights W c/ -o d.npy
```
";
        assert_eq!(
            commands(md, &["ndt"])?,
            [
                DocCommand {
                    line: 3,
                    argv: ["ndt", "cells", "a", "--output", "b/"]
                        .map(String::from)
                        .to_vec(),
                },
                DocCommand {
                    line: 17,
                    argv: ["ndt", "describe", "--weights", "W", "c/", "-o", "d.npy"]
                        .map(String::from)
                        .to_vec(),
                },
            ]
        );
        let xtask = commands(md, &["cargo", "xtask"])?;
        assert_eq!(xtask.len(), 1);
        assert_eq!((xtask[0].line, xtask[0].argv.len()), (5, 3));
        let err = commands("```\nndt 'a\n```\n", &["ndt"]).unwrap_err();
        assert!(err.contains("line 2") && err.contains("quote"), "{err}");
        Ok(())
    }
}
