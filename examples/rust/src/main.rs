//! lbcs-example-watch: follows a running lbcs run read-only and prints, for every step it
//! sees, each swarm's centroid, as CSV on stdout:
//!
//! ```text
//! step,round,t,swarm,cx,cy,individuals
//! 0,0,0.0,red,8.771970082155779,6.756877745652741,8
//! ```
//!
//! Usage: `lbcs-example-watch [--run RUN_ID] [--every N] [--timeout-ms MS]`. Without `--run`
//! it attaches to the one run in progress on this machine (from the run registry that
//! `lbcs-monitor watch` lists). It only subscribes: it cannot slow the run or change it, and a
//! watcher that falls behind loses the oldest samples (counted at the end), never the run's.
//!
//! Every lbcs call is in `attach.rs`; this file is argument parsing and printing.

mod attach;

use std::io::Write;
use std::time::Duration;

use attach::{Run, RunStatus, StepStart};
use lbcs::error::{Failure, exit};

/// Between two sweeps over the state subscribers. The subscriber buffers hold a window and a
/// step of samples per swarm, so what arrives meanwhile waits there.
const SWEEP_PERIOD: Duration = Duration::from_millis(5);

const USAGE: &str = "usage: lbcs-example-watch [--run RUN_ID] [--every N] [--timeout-ms MS]
  --run RUN_ID     the run to follow (default: the one run in progress on this machine)
  --every N        print every N-th step (default 1; the run's last step is always printed)
  --timeout-ms MS  how long to wait for the run to answer (default 10000)";

#[derive(Debug)]
struct Args {
    run: Option<String>,
    every: u64,
    timeout: Duration,
}

fn parse_args(mut words: impl Iterator<Item = String>) -> Result<Args, Failure> {
    let mut args = Args {
        run: None,
        every: 1,
        timeout: Duration::from_millis(10_000),
    };
    let bad = |what: String| Failure::bad_input(format!("error: {what}\n{USAGE}"));
    while let Some(word) = words.next() {
        let mut value = || {
            words
                .next()
                .ok_or_else(|| bad(format!("flag `{word}` needs a value")))
        };
        match word.as_str() {
            "--run" => args.run = Some(value()?),
            "--every" => {
                let v = value()?;
                args.every = v
                    .parse()
                    .ok()
                    .filter(|&n| n >= 1)
                    .ok_or_else(|| bad(format!("`--every {v}`: give a whole number ≥ 1")))?;
            }
            "--timeout-ms" => {
                let v = value()?;
                let ms = v
                    .parse()
                    .map_err(|_| bad(format!("`--timeout-ms {v}`: give milliseconds")))?;
                args.timeout = Duration::from_millis(ms);
            }
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(exit::OK);
            }
            _ => return Err(bad(format!("unknown argument `{word}`"))),
        }
    }
    Ok(args)
}

/// The run to follow when none is named: the only one in progress.
fn only_run_in_progress() -> Result<String, Failure> {
    let mut runs = attach::runs_in_progress();
    match runs.len() {
        0 => Err(Failure::bad_input(
            "error: no run is in progress on this machine\n  fix: start one with `lbcs-world run`, or name it with --run RUN_ID to wait for it",
        )),
        1 => Ok(runs.remove(0).run_id),
        _ => {
            let list: Vec<String> = runs
                .iter()
                .map(|r| format!("{} ({})", r.run_id, r.out.display()))
                .collect();
            Err(Failure::bad_input(format!(
                "error: {} runs are in progress: {}\n  fix: choose one with --run RUN_ID",
                runs.len(),
                list.join(", ")
            )))
        }
    }
}

/// What has been printed of each swarm, to leave out repeats (a rejected dopri5 trial starts
/// its step again; a restarted agent publishes its predecessor's latest states again) and to
/// count the steps a slow watcher lost.
struct Follow {
    every: u64,
    last_step: Vec<Option<u64>>,
    missed: u64,
}

impl Follow {
    fn line(&mut self, swarm: usize, name: &str, s: &StepStart) -> Option<String> {
        let last = &mut self.last_step[swarm];
        if last.is_some_and(|l| s.step <= l) {
            return None;
        }
        let expected = last.map_or(s.step, |l| l + 1);
        self.missed += s.step.saturating_sub(expected);
        *last = Some(s.step);
        (s.step.is_multiple_of(self.every) || s.last).then(|| {
            format!(
                "{},{},{:?},{name},{:?},{:?},{}\n",
                s.step, s.round, s.t, s.cx, s.cy, s.individuals
            )
        })
    }
}

fn watch(args: &Args) -> Result<i32, Failure> {
    let run_id = match &args.run {
        Some(id) => id.clone(),
        None => only_run_in_progress()?,
    };
    let mut run = Run::attach(&run_id, args.timeout)?;
    eprintln!(
        "watching run {run_id}: swarms {}",
        run.swarm_names.join(", ")
    );
    let mut follow = Follow {
        every: args.every,
        last_step: vec![None; run.swarm_names.len()],
        missed: 0,
    };
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut text = String::from("step,round,t,swarm,cx,cy,individuals\n");
    loop {
        // The clock first: once it says stop, every state was published before it, so the
        // sweep after it finds whatever is still queued.
        let status = run.status()?;
        for (k, name) in run.swarm_names.iter().enumerate() {
            run.step_starts(k, |s| {
                if let Some(line) = follow.line(k, name, &s) {
                    text.push_str(&line);
                }
            })?;
        }
        if out
            .write_all(text.as_bytes())
            .and_then(|()| out.flush())
            .is_err()
        {
            // The reader went away (`... | head`): nothing left to show.
            return Ok(exit::OK);
        }
        text.clear();
        match status {
            RunStatus::Running => {}
            RunStatus::Stopped(how) => {
                if follow.missed > 0 {
                    eprintln!(
                        "this watcher fell behind: {} step(s) of the swarms were overwritten between two sweeps",
                        follow.missed
                    );
                }
                eprintln!("run {run_id} {how}");
                return Ok(exit::OK);
            }
            RunStatus::Gone => {
                return Err(Failure::runtime(format!(
                    "error: the world of run `{run_id}` is gone"
                )));
            }
        }
        if !run.nap(SWEEP_PERIOD) {
            return Ok(exit::INTERRUPTED);
        }
    }
}

fn main() {
    let code = match parse_args(std::env::args().skip(1)).and_then(|args| watch(&args)) {
        Ok(code) => code,
        Err(f) => {
            eprintln!("{}", f.message);
            f.code
        }
    };
    std::process::exit(code);
}
