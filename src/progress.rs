//! Progress bars: drawn on stderr when it is a terminal, hidden in pipes.

use std::io::IsTerminal;

/// Whether progress bars should be drawn (stderr is a terminal).
pub fn interactive() -> bool {
    std::io::stderr().is_terminal()
}

/// A progress bar of `len` steps counting `what`, with the caller's message (losses, rates)
/// after it, hidden unless [`interactive`].
pub fn bar(len: u64, what: &str) -> indicatif::ProgressBar {
    if !interactive() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template(&format!(
        "{{bar:40}} {{pos}}/{{len}} {what} [{{elapsed}} < {{eta}}] {{msg}}"
    )) {
        bar.set_style(style);
    }
    bar
}
