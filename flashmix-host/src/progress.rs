//! Progress for the `flashmix` command: a bar on a terminal, and where stderr is not one
//! (a log file, CI, `nohup`), where indicatif would draw nothing, a plain line at most
//! every [`LOG_EVERY`]: what, how far, how fast, how long to go.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};
use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The least time between two progress lines in a log.
pub const LOG_EVERY: Duration = Duration::from_secs(5);

/// A progress bar for `what`, counted in `unit`s; give it its length with
/// `set_length`, or call [`unknown_length`] where the count is not known ahead.
pub fn bar(what: &str, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    let terminal = std::io::stderr().is_terminal();
    let template = if terminal {
        format!("{{msg}} [{{bar:40}}] {{pos}}/{{len}} {unit} ({{per_sec}}, eta {{eta}})")
    } else {
        format!("{{msg}}: {{pos}}/{{len}} {unit} ({{per_sec}}, eta {{eta}})")
    };
    set_template(&bar, &template);
    bar.set_message(what.to_string());
    if !terminal {
        bar.set_draw_target(ProgressDrawTarget::term_like_with_hz(
            Box::new(LogLines::default()),
            1,
        ));
    }
    bar
}

fn set_template(bar: &ProgressBar, template: &str) {
    let style = ProgressStyle::with_template(template)
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
}

/// Shows `bar` as a count (`done`, rate) without a total or time to go, for inputs read
/// as a stream.
pub fn unknown_length(bar: &ProgressBar, unit: &str) {
    set_template(bar, &format!("{{msg}}: {{pos}} {unit} ({{per_sec}})"));
}

/// A draw target that writes whole lines to stderr, at most one per [`LOG_EVERY`].
#[derive(Debug, Default)]
pub struct LogLines {
    last: Mutex<Option<Instant>>,
}

impl LogLines {
    fn line(&self, s: &str) -> std::io::Result<()> {
        let s = s.trim();
        if s.is_empty() {
            return Ok(());
        }
        let mut last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        if last.is_some_and(|t| t.elapsed() < LOG_EVERY) {
            return Ok(());
        }
        *last = Some(Instant::now());
        writeln!(std::io::stderr(), "{s}")
    }
}

impl TermLike for LogLines {
    fn width(&self) -> u16 {
        120
    }
    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        self.line(s)
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.line(s)
    }
    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}
