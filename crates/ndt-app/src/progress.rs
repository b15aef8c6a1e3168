//! The one progress-bar style of the command-line tools: `{bar} done/total unit, rate, eta`.

use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar over `len` items called `unit` (e.g. "clouds"), drawn on stderr (hidden when
/// stderr is not a terminal).
pub fn bar(len: u64, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    let template = format!("{{bar:40}} {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}}");
    if let Ok(style) = ProgressStyle::with_template(&template) {
        bar.set_style(style);
    }
    bar
}
