//! The sweep's progress over its runs: a bar on a terminal (done, running, failed, ETA), and
//! one line per finished run either way.

use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
    running: usize,
    failed: usize,
    /// Runs this invocation carried out (not those a `--resume` found done).
    executed: usize,
    started: Instant,
}

impl Progress {
    /// A bar over `total` runs of which `done` (`failed` of them) are done already.
    pub fn new(total: usize, done: usize, failed: usize) -> Progress {
        let bar = ProgressBar::new(total as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} sweep [{bar:30}] {pos}/{len} runs done · {msg} · {elapsed} · ETA {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_position(done as u64);
        // Runs found done took no time now: the ETA counts only the runs carried out.
        bar.reset_eta();
        bar.enable_steady_tick(Duration::from_secs(1));
        let p = Progress {
            bar,
            running: 0,
            failed,
            executed: 0,
            started: Instant::now(),
        };
        p.show();
        p
    }

    fn show(&self) {
        self.bar
            .set_message(format!("{} running, {} failed", self.running, self.failed));
    }

    pub fn started(&mut self) {
        self.running += 1;
        self.show();
    }

    /// A run ended: `line` says how; `counted` is false for one that was interrupted, which
    /// stays to do.
    pub fn ended(&mut self, line: &str, ok: bool, counted: bool) {
        self.running -= 1;
        if counted {
            self.executed += 1;
            self.failed += usize::from(!ok);
            self.bar.inc(1);
        }
        self.show();
        self.line(line);
    }

    /// A line above the bar (or on stderr alone where there is no bar).
    pub fn line(&self, text: &str) {
        self.bar.suspend(|| eprintln!("{text}"));
    }

    /// Runs carried out and the wall time since the sweep started.
    pub fn finish(&self) -> (usize, Duration) {
        self.bar.finish_and_clear();
        (self.executed, self.started.elapsed())
    }
}
