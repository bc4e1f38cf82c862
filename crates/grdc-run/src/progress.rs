//! Training progress display: an `indicatif` bar on a terminal, plain periodic lines
//! elsewhere (pipes, log files, CI).
//!
//! The bar shows env steps, steps per second, the latest training return and win rate, and
//! the estimated time left. Without a terminal (or with `CI` set) a line such as
//!
//! ```text
//! [  12.0%] env_step 120000/1000000  sps 8410  return -57.312  win 0.250  eta 1m45s
//! ```
//!
//! is printed to standard output at most every `interval` seconds, and once at the end.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// What to show at an update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProgressStats {
    /// Env steps so far.
    pub env_step: u64,
    /// Env steps per second (recent).
    pub sps: f64,
    /// Latest mean training return, if any episode finished.
    pub episode_return: Option<f64>,
    /// Latest training win rate (combat tasks).
    pub win_rate: Option<f64>,
}

/// Display mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressMode {
    /// A bar when stdout is a terminal and `CI` is unset, else plain lines.
    Auto,
    /// Always the bar.
    Bar,
    /// Always plain lines.
    Plain,
    /// Nothing.
    Quiet,
}

enum Sink {
    Bar(ProgressBar),
    Plain {
        out: Box<dyn Write + Send>,
        interval: Duration,
        /// When the last line was printed.
        last: Option<Instant>,
        /// The last line printed, so that [`Progress::finish`] does not repeat it.
        printed: Option<String>,
    },
    Quiet,
}

/// A progress display for a run of `total` env steps.
pub struct Progress {
    total: u64,
    start: Instant,
    start_step: u64,
    sink: Sink,
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Progress").field("total", &self.total).finish_non_exhaustive()
    }
}

/// Whether the bar would be used in [`ProgressMode::Auto`].
pub fn bar_wanted() -> bool {
    std::io::stdout().is_terminal() && std::env::var_os("CI").is_none()
}

impl Progress {
    /// A display starting at `start_step` (non-zero when resuming) of `total`; plain lines
    /// at most every `interval`.
    pub fn new(total: u64, start_step: u64, mode: ProgressMode, interval: Duration) -> Self {
        let use_bar = match mode {
            ProgressMode::Auto => bar_wanted(),
            ProgressMode::Bar => true,
            ProgressMode::Plain | ProgressMode::Quiet => false,
        };
        let sink = if mode == ProgressMode::Quiet {
            Sink::Quiet
        } else if use_bar {
            let bar = ProgressBar::new(total);
            let style = ProgressStyle::with_template(
                "{bar:30.cyan/blue} {human_pos}/{human_len} steps  {msg}  eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_position(start_step);
            Sink::Bar(bar)
        } else {
            Sink::Plain { out: Box::new(std::io::stdout()), interval, last: None, printed: None }
        };
        Self { total, start: Instant::now(), start_step, sink }
    }

    /// Plain lines to `out` (used by tests and log redirection).
    pub fn plain_to(
        total: u64,
        start_step: u64,
        out: Box<dyn Write + Send>,
        interval: Duration,
    ) -> Self {
        Self {
            total,
            start: Instant::now(),
            start_step,
            sink: Sink::Plain { out, interval, last: None, printed: None },
        }
    }

    /// Show `stats`.
    pub fn update(&mut self, stats: &ProgressStats) {
        let eta = self.eta(stats.env_step);
        match &mut self.sink {
            Sink::Bar(bar) => {
                bar.set_position(stats.env_step.min(self.total));
                bar.set_message(format_stats(stats));
            }
            Sink::Plain { out, interval, last, printed } => {
                if last.is_none_or(|t| t.elapsed() >= *interval) {
                    *last = Some(Instant::now());
                    print_plain(out, printed, format_line(stats, self.total, eta));
                }
            }
            Sink::Quiet => {}
        }
    }

    /// A line for the user during the run (a GRDC prune): printed above the bar, or to
    /// standard error beside plain lines; nothing when quiet.
    pub fn note(&mut self, line: &str) {
        match &mut self.sink {
            Sink::Bar(bar) => bar.suspend(|| eprint_best_effort(line)),
            Sink::Plain { .. } => eprint_best_effort(line),
            Sink::Quiet => {}
        }
    }

    /// Final display (always printed in plain mode).
    pub fn finish(&mut self, stats: &ProgressStats) {
        let eta = self.eta(stats.env_step);
        match &mut self.sink {
            Sink::Bar(bar) => {
                bar.set_position(stats.env_step.min(self.total));
                bar.finish_with_message(format_stats(stats));
            }
            Sink::Plain { out, printed, .. } => {
                let line = format_line(stats, self.total, eta);
                if printed.as_deref() != Some(line.as_str()) {
                    print_plain(out, printed, line);
                }
            }
            Sink::Quiet => {}
        }
    }

    fn eta(&self, env_step: u64) -> Option<Duration> {
        let done = env_step.saturating_sub(self.start_step);
        let left = self.total.saturating_sub(env_step);
        let secs = self.start.elapsed().as_secs_f64();
        (done > 0 && secs > 0.0).then(|| Duration::from_secs_f64(left as f64 * secs / done as f64))
    }
}

/// Print one plain line and remember it. Progress output is best effort: a closed pipe must
/// not stop training.
fn print_plain(out: &mut Box<dyn Write + Send>, printed: &mut Option<String>, line: String) {
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
    *printed = Some(line);
}

fn format_stats(s: &ProgressStats) -> String {
    let mut out = format!("sps {:.0}", s.sps);
    if let Some(r) = s.episode_return {
        out.push_str(&format!("  return {r:.3}"));
    }
    if let Some(w) = s.win_rate {
        out.push_str(&format!("  win {w:.3}"));
    }
    out
}

/// Format a duration as `1h02m`, `1m45s` or `12s`.
pub fn format_duration(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, s / 60 % 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// `line` on standard error; one that cannot be written (a closed pipe, a full disk) is
/// lost and nothing else.
fn eprint_best_effort(line: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// One plain progress line.
pub fn format_line(s: &ProgressStats, total: u64, eta: Option<Duration>) -> String {
    // The last iteration may run past the budget: the bar stops at 100 %.
    let pct =
        if total == 0 { 100.0 } else { (100.0 * s.env_step as f64 / total as f64).min(100.0) };
    let eta = eta.map_or_else(|| "?".to_string(), format_duration);
    format!("[{pct:6.1}%] env_step {}/{}  {}  eta {eta}", s.env_step, total, format_stats(s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn line_format() {
        let s = ProgressStats {
            env_step: 120_000,
            sps: 8410.4,
            episode_return: Some(-57.3124),
            win_rate: Some(0.25),
        };
        assert_eq!(
            format_line(&s, 1_000_000, Some(Duration::from_secs(105))),
            "[  12.0%] env_step 120000/1000000  sps 8410  return -57.312  win 0.250  eta 1m45s"
        );
        assert_eq!(format_duration(Duration::from_secs(3720)), "1h02m");
        // A last iteration past the budget fills the bar, no more.
        let past = ProgressStats { env_step: 800, ..s };
        assert!(format_line(&past, 200, None).starts_with("[ 100.0%] env_step 800/200 "));
    }

    #[test]
    fn plain_mode_rate_limits() {
        let buf = Shared::default();
        let mut p = Progress::plain_to(100, 0, Box::new(buf.clone()), Duration::from_secs(3600));
        for i in 1..=10 {
            p.update(&ProgressStats { env_step: i * 10, ..Default::default() });
        }
        p.finish(&ProgressStats { env_step: 100, ..Default::default() });
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        assert_eq!(text.lines().count(), 2, "{text}");
        assert!(text.lines().last().unwrap().contains("100/100"));
    }

    #[test]
    fn plain_finish_does_not_repeat_the_last_line() {
        let buf = Shared::default();
        let mut p = Progress::plain_to(100, 0, Box::new(buf.clone()), Duration::ZERO);
        let done = ProgressStats { env_step: 100, ..Default::default() };
        p.update(&ProgressStats { env_step: 50, ..Default::default() });
        p.update(&done);
        p.finish(&done);
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        assert_eq!(text.lines().count(), 2, "{text}");
    }
}
