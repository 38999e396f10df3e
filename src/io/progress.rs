//! Progress bars with ETA for the long stages (hidden when disabled or not on a terminal).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A progress bar of `len` steps labelled `label`; hidden when `enabled` is false.
pub fn bar(enabled: bool, len: u64, label: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    if !enabled {
        pb.set_draw_target(ProgressDrawTarget::hidden());
        return pb;
    }
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>7} [{elapsed_precise}] {wide_bar} {pos}/{len} (ETA {eta}) {msg}",
        )
        .expect("valid template"),
    );
    pb.set_prefix(label.to_string());
    pb
}

/// Prints a line above the bar, or to stderr when the bar is hidden (not a terminal,
/// e.g. a log file), so that logs keep the messages a terminal shows.
pub fn say(pb: &ProgressBar, msg: impl AsRef<str>) {
    if pb.is_hidden() {
        eprintln!("{}", msg.as_ref());
    } else {
        pb.println(msg.as_ref());
    }
}
