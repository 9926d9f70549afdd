//! Progress bars for long runs (collection, training, evaluation): one style everywhere, hidden
//! when the caller asks for quiet.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` steps labelled `msg`; a hidden one (draws nothing) when `enabled` is false.
pub fn progress_bar(enabled: bool, len: u64, msg: &'static str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} ({per_sec}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(msg);
    bar
}
