//! The progress bar of a long run (`sim`, `run`, `replay`): simulated (or recorded) time
//! against the run's limit. Drawn only when stderr is a terminal, so tests, CI and
//! redirected output stay quiet.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// A run's progress bar; nothing at all when stderr is not a terminal.
pub struct RunProgress {
    bar: Option<ProgressBar>,
    /// The position last set, in tenths of a second (the bar's unit).
    shown_ds: u64,
}

/// Tenths of a second in `t_s` (negative and non-finite times are 0).
fn tenths(t_s: f64) -> u64 {
    if t_s.is_finite() && t_s > 0.0 {
        (t_s * 10.0) as u64
    } else {
        0
    }
}

impl RunProgress {
    /// A bar from 0 to `length_s` seconds of run time, shown on a terminal only.
    pub fn new(length_s: f64) -> Self {
        Self::with_target(length_s, std::io::stderr().is_terminal())
    }

    /// A bar that is drawn on stderr when `visible`, else nothing.
    fn with_target(length_s: f64, visible: bool) -> Self {
        let length = tenths(length_s);
        let bar = (visible && length > 0).then(|| {
            // The template is a constant: should it not parse, the default bar will do.
            let style =
                ProgressStyle::with_template("{wide_bar} {msg} ({elapsed} wall, about {eta} left)")
                    .unwrap_or_else(|_| ProgressStyle::default_bar());
            let bar = ProgressBar::with_draw_target(Some(length), ProgressDrawTarget::stderr())
                .with_style(style);
            bar.set_message(format!("0.0 / {:.1} s", length_s));
            bar
        });
        Self { bar, shown_ds: 0 }
    }

    /// Whether anything is drawn.
    pub fn is_visible(&self) -> bool {
        self.bar.is_some()
    }

    /// Run time is now `now_s`. The bar redraws at most every tenth of a second of run time
    /// (and indicatif rate-limits the drawing itself).
    pub fn set(&mut self, now_s: f64) {
        let Some(bar) = &self.bar else {
            return;
        };
        let position = tenths(now_s);
        if position != self.shown_ds {
            self.shown_ds = position;
            bar.set_position(position);
            let length = bar.length().unwrap_or(0);
            bar.set_message(format!(
                "{:.1} / {:.1} s",
                position as f64 / 10.0,
                length as f64 / 10.0
            ));
        }
    }

    /// Print a line (through `print`) without tearing the bar.
    pub fn println(&self, print: impl FnOnce()) {
        match &self.bar {
            Some(bar) => bar.suspend(print),
            None => print(),
        }
    }
}

impl Drop for RunProgress {
    fn drop(&mut self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bar_off_a_terminal_draws_nothing_and_takes_any_time() {
        let mut progress = RunProgress::with_target(120.0, false);
        assert!(!progress.is_visible());
        progress.set(12.0);
        progress.set(f64::NAN);
        let mut printed = false;
        progress.println(|| printed = true);
        assert!(printed);
    }

    #[test]
    fn a_visible_bar_counts_tenths_of_the_run_time() {
        let mut progress = RunProgress::with_target(120.0, true);
        assert!(progress.is_visible());
        progress.set(12.34);
        let bar = progress.bar.as_ref().expect("visible");
        assert_eq!(bar.length(), Some(1200));
        assert_eq!(bar.position(), 123);
        // No length, no bar.
        assert!(!RunProgress::with_target(0.0, true).is_visible());
        assert!(!RunProgress::with_target(f64::INFINITY, true).is_visible());
    }
}
