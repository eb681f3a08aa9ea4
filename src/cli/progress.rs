//! The capture progress bar on stderr, drawn from the runner's per-frame events.

use rgbn::capture::FrameEvent;

/// A bar that appears with the first frame that lands and clears itself when dropped;
/// with `show` false it draws nothing (for `--json` and non-interactive runs).
pub struct FrameBar {
    show: bool,
    bar: Option<indicatif::ProgressBar>,
}

impl FrameBar {
    pub fn new(show: bool) -> Self {
        Self { show, bar: None }
    }

    pub fn on_frame(&mut self, e: &FrameEvent<'_>) {
        if !self.show {
            return;
        }
        let bar = self.bar.get_or_insert_with(|| {
            let b = indicatif::ProgressBar::new(e.total as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} capture [{bar:30}] {pos}/{len} frames, eta {eta} {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        bar.set_position(e.landed as u64);
    }
}

impl Drop for FrameBar {
    fn drop(&mut self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
