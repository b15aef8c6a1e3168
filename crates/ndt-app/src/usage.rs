//! Command-line usage errors (clap) as the one `error: ...` line every failure of the tools
//! prints.

/// The one line of a clap usage error (an unknown value, a missing flag): clap's message with
/// the lines joined, without the leading `error: ` and the "For more information" hint.
pub fn usage_error_line(err: &clap::Error) -> String {
    let text = err.render().to_string();
    let parts: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("For more information"))
        .collect();
    let line = parts.join(" ");
    line.strip_prefix("error: ").unwrap_or(&line).to_string()
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::usage_error_line;

    #[derive(Debug, Clone, Copy, clap::ValueEnum)]
    enum Colour {
        Red,
        Blue,
    }

    #[derive(Debug, Parser)]
    struct Cli {
        #[arg(long, value_enum)]
        colour: Colour,
    }

    #[test]
    fn an_unknown_value_is_one_line_with_the_possible_values() {
        let err = Cli::try_parse_from(["x", "--colour", "green"]).unwrap_err();
        let line = usage_error_line(&err);
        assert!(!line.contains('\n'), "{line}");
        assert!(!line.starts_with("error:"), "{line}");
        for needle in ["green", "--colour", "red", "blue"] {
            assert!(line.contains(needle), "{needle} not in {line}");
        }
        assert!(!line.contains("For more information"), "{line}");
        let err = Cli::try_parse_from(["x"]).unwrap_err();
        let line = usage_error_line(&err);
        assert!(line.contains("--colour") && !line.contains('\n'), "{line}");
    }
}
