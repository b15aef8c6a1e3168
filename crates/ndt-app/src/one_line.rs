//! Multi-line library errors as the one line the tools print.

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

#[cfg(test)]
mod tests {
    use super::one_line;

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
