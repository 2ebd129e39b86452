//! Progress of long work: an indicatif bar on a terminal, plain lines otherwise. indicatif draws nothing when
//! stderr is not a terminal, so a run under `nohup` or CI would be silent for an hour; there every stage
//! writes one line when it starts and then one about every 30 s (position, the stage's message such as the
//! loss and points per second, elapsed time and ETA).

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

/// Seconds between plain progress lines of one stage.
const PLAIN_EVERY: Duration = Duration::from_secs(30);

/// A bar for `len` steps (0: unknown yet) of the stage `what`.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    if std::io::stderr().is_terminal() {
        let pb = ProgressBar::new(len);
        pb.set_style(
            ProgressStyle::with_template("{spinner} {prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})")
                .expect("valid template")
                .progress_chars("=> "),
        );
        pb.set_prefix(what.to_string());
        pb
    } else {
        plain(len, what, Box::new(std::io::stderr()), PLAIN_EVERY)
    }
}

/// A bar that writes plain lines to `out`: the first draw at once, then at most one per `every`.
fn plain(len: u64, what: &str, out: Box<dyn Write + Send>, every: Duration) -> ProgressBar {
    let log =
        PlainLog { out: Mutex::new(out), state: Mutex::new(LineState { line: String::new(), last: None }), every };
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::term_like_with_hz(Box::new(log), 1));
    pb.set_style(
        ProgressStyle::with_template("{prefix}: {pos}/{len} {msg} (elapsed {elapsed}, eta {eta})")
            .expect("valid template"),
    );
    pb.set_prefix(what.to_string());
    pb
}

struct LineState {
    /// What indicatif drew since the last flush.
    line: String,
    /// When a line was last written.
    last: Option<Instant>,
}

struct PlainLog {
    out: Mutex<Box<dyn Write + Send>>,
    state: Mutex<LineState>,
    every: Duration,
}

impl std::fmt::Debug for PlainLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PlainLog")
    }
}

impl TermLike for PlainLog {
    fn width(&self) -> u16 {
        200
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
        self.write_str(s)
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        let mut st = self.state.lock().expect("progress state");
        if !s.trim().is_empty() {
            st.line = s.trim_end().to_string();
        }
        Ok(())
    }
    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        let mut st = self.state.lock().expect("progress state");
        let due = st.last.is_none_or(|t| t.elapsed() >= self.every);
        if due && !st.line.is_empty() {
            let line = std::mem::take(&mut st.line);
            st.last = Some(Instant::now());
            let mut out = self.out.lock().expect("progress output");
            writeln!(out, "{line}")?;
            out.flush()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().write(b)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// Off a terminal a stage writes a line at once and then one per interval, with its position and message.
    #[test]
    fn plain_progress_writes_a_line_at_the_start_and_then_one_per_interval() {
        let buf = Shared::default();
        let pb = plain(100, "training `x`", Box::new(buf.clone()), Duration::from_millis(400));
        pb.set_message("loss 2.000, 1000 points/s");
        pb.inc(1);
        pb.tick();
        for k in 0..30 {
            std::thread::sleep(Duration::from_millis(50));
            pb.set_message(format!("loss {:.3}, 1000 points/s", 2.0 - k as f64 / 100.0));
            pb.inc(1);
            pb.tick();
        }
        pb.finish_and_clear();
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        // The stage announces itself when it starts, then reports its position, message and ETA.
        assert!(!lines.is_empty() && lines[0].starts_with("training `x`: ") && lines[0].contains("/100"), "{text}");
        assert!(
            lines[1..].iter().any(|l| l.contains("/100 loss 1.") && l.contains("points/s") && l.contains("eta")),
            "{text}"
        );
        // About 1.5 s of work at one line per 0.4 s: the first and a few more, not one per step.
        assert!((2..=6).contains(&lines.len()), "{} lines: {text}", lines.len());
        assert!(lines.iter().all(|l| !l.contains('\u{1b}')), "no terminal escapes: {text}");
    }
}
