//! Errors as the one line the tools print.

/// A multi-line error (a weight mismatch lists every tensor) as one line: the first line, the
/// first detail and the number of further details.
pub fn one_line(message: &str) -> String {
    let mut lines = message.lines().map(str::trim).filter(|l| !l.is_empty());
    let mut s = lines.next().unwrap_or_default().to_string();
    let rest: Vec<&str> = lines.collect();
    if let Some(first) = rest.first() {
        s.push_str(&format!("; first: {first}"));
        if rest.len() > 1 {
            s.push_str(&format!(" (and {} more)", rest.len() - 1));
        }
    }
    s
}

/// An error and its causes on one line, `{:#}`-style (`outer: inner: ...`), leaving out a cause
/// whose text the line already ends with (library errors that print their IO source themselves
/// and also return it as `source()`).
pub fn error_line(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = one_line(&cause.to_string());
        if line.is_empty() {
            line = text;
        } else if !line.ends_with(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::{error_line, one_line};

    #[derive(Debug)]
    struct Wrapped(std::io::Error);

    impl std::fmt::Display for Wrapped {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "a.bin: {}", self.0)
        }
    }

    impl std::error::Error for Wrapped {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn error_line_joins_causes_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let err = anyhow::Error::new(Wrapped(io())).context("reading the set");
        assert_eq!(error_line(&err), "reading the set: a.bin: gone");
        let err = anyhow::Error::new(io()).context("opening a.bin");
        assert_eq!(error_line(&err), "opening a.bin: gone");
        let err = anyhow::anyhow!("first\n  detail").context("outer");
        assert_eq!(error_line(&err), "outer: first; first: detail");
    }

    #[test]
    fn keeps_the_first_line_and_detail_and_counts_the_rest() {
        assert_eq!(one_line("a: bad"), "a: bad");
        assert_eq!(one_line("a: bad\n  x\n"), "a: bad; first: x");
        assert_eq!(
            one_line("a: bad\n  x\n  y\n  z"),
            "a: bad; first: x (and 2 more)"
        );
    }
}
