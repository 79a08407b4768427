//! Runs the sweep's runs, up to one per CPU slot at a time, each as a child `lbcs-world run`
//! in a process group of its own, inside its slot's CPUs. A thread per child waits for its
//! exit (without reaping it, so its pid cannot be reused before the scheduler is done with
//! it) and says so on a channel, on which Ctrl-C and SIGTERM arrive too: the scheduler sleeps
//! until one of them comes. On a signal it starts no further run, passes SIGINT to every
//! running run's world (which stops its run in order, exit 130) and waits for them all. A run
//! starts with SIGINT ignored until it handles it (see `signals`), so the sweep repeats the
//! SIGINT every second to the runs that have not exited yet.

use std::collections::{HashMap, VecDeque};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::time::Duration;

use lbcs::error::{Failure, exit};

use super::progress::Progress;
use super::record::{INPUT_TOML, WORLD_LOG};
use super::{cpus, signals};
use crate::children::{OrphanGuard, guard_child};

/// One run to start: its directory (prepared, with its input scenario), id and fault count.
#[derive(Debug, Clone)]
pub struct Job {
    pub dir: PathBuf,
    pub run_id: String,
    pub chaos: Option<u32>,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// Its world exited with this code (128 + N for a world killed by signal N).
    Exited(i32),
    /// It was interrupted (by the sweep's Ctrl-C or from outside): it stays to do.
    Interrupted,
}

enum Event {
    Exited(usize),
    Signal(i32),
}

#[derive(Debug)]
pub struct Executor {
    tx: Sender<Event>,
    rx: Receiver<Event>,
    exe: PathBuf,
}

/// How the runs went: whether a signal stopped the sweep.
#[derive(Debug, Clone, Copy)]
pub struct Outcome {
    pub interrupted: bool,
}

/// How often a stopping sweep repeats its SIGINT to the runs still running.
const REPEAT_STOP: Duration = Duration::from_secs(1);

/// What the caller makes of a run's end: whether it counts as ok, and the line to print.
pub type Verdict = (bool, String);

impl Executor {
    /// Takes over SIGINT and SIGTERM (before any other thread starts: see `signals`).
    pub fn new() -> Result<Executor, Failure> {
        let exe = std::env::current_exe()
            .map_err(|e| Failure::runtime(format!("cannot find the lbcs-world binary: {e}")))?;
        let (tx, rx) = channel();
        signals::deliver(tx.clone(), Event::Signal);
        Ok(Executor { tx, rx, exe })
    }

    /// Runs `jobs` in order on `slots` (a CPU set each); `on_end` learns of each run's end.
    pub fn run(
        &self,
        jobs: &[Job],
        slots: &[Vec<usize>],
        progress: &mut Progress,
        mut on_end: impl FnMut(usize, End) -> Result<Verdict, Failure>,
    ) -> Result<Outcome, Failure> {
        let mut queue: VecDeque<usize> = (0..jobs.len()).collect();
        let mut free: Vec<usize> = (0..slots.len()).rev().collect();
        let mut running: HashMap<usize, (Child, usize)> = HashMap::new();
        let mut stopping: Option<i32> = None;
        let mut failure: Option<Failure> = None;
        loop {
            while stopping.is_none() && !free.is_empty() && !queue.is_empty() {
                let (j, slot) = (
                    queue.pop_front().unwrap_or_default(),
                    free.pop().unwrap_or_default(),
                );
                match self.spawn(&jobs[j], &slots[slot]) {
                    Ok(child) => {
                        self.watch(j, child.id());
                        running.insert(j, (child, slot));
                        progress.started();
                    }
                    Err(f) => {
                        failure = Some(f);
                        stopping = Some(libc::SIGTERM);
                        forward(&running);
                    }
                }
            }
            if running.is_empty() {
                break;
            }
            let event = match stopping {
                None => self.rx.recv().map_err(|_| RecvTimeoutError::Disconnected),
                Some(_) => self.rx.recv_timeout(REPEAT_STOP),
            };
            match event {
                Err(RecvTimeoutError::Timeout) => forward(&running),
                Err(RecvTimeoutError::Disconnected) => break,
                Ok(Event::Exited(j)) => {
                    let Some((mut child, slot)) = running.remove(&j) else {
                        continue;
                    };
                    free.push(slot);
                    let status = child.wait().map_err(|e| {
                        Failure::runtime(format!("cannot reap run {}: {e}", jobs[j].run_id))
                    })?;
                    let end = end_of(status, stopping.is_some());
                    let (ok, line) = on_end(j, end)?;
                    progress.ended(&line, ok, end != End::Interrupted);
                }
                Ok(Event::Signal(sig)) => {
                    if stopping.is_none() {
                        progress.line(&format!(
                            "sweep: {}: stopping {} running run(s); the table keeps every finished one (continue with --resume)",
                            signal_name(sig),
                            running.len()
                        ));
                    }
                    stopping = Some(sig);
                    forward(&running);
                }
            }
        }
        match failure {
            Some(f) => Err(f),
            None => Ok(Outcome {
                interrupted: stopping.is_some(),
            }),
        }
    }

    fn spawn(&self, job: &Job, cpus: &[usize]) -> Result<Child, Failure> {
        let log_path = job.dir.join(WORLD_LOG);
        let log = std::fs::File::create(&log_path)
            .map_err(|e| lbcs::error::io_failure("create", &log_path, e))?;
        let log2 = log
            .try_clone()
            .map_err(|e| lbcs::error::io_failure("open", &log_path, e))?;
        let mut cmd = Command::new(&self.exe);
        cmd.arg("run")
            .arg(job.dir.join(INPUT_TOML))
            .arg("--out")
            .arg(&job.dir)
            .arg("--run-id")
            .arg(&job.run_id);
        if let Some(n) = job.chaos {
            cmd.arg("--chaos").arg(n.to_string());
        }
        cmd.stdin(Stdio::null()).stdout(log).stderr(log2);
        // Its own process group: a terminal's Ctrl-C reaches the sweep alone, which passes it
        // on once, in order. The world stops in order (SIGTERM) when the sweep dies.
        cmd.process_group(0);
        guard_child(&mut cmd, &[], OrphanGuard::StopInOrder);
        let mask = cpus::mask(cpus);
        // SAFETY: only async-signal-safe calls (sigprocmask, sched_setaffinity) between fork
        // and exec, on data prepared before the fork.
        unsafe {
            cmd.pre_exec(move || {
                signals::unblock_all_in_child();
                signals::ignore_interrupt_in_child();
                if let Some(mask) = &mask {
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), mask);
                }
                Ok(())
            });
        }
        cmd.spawn().map_err(|e| {
            Failure::runtime(format!(
                "cannot start `{} run` for {}: {e}",
                self.exe.display(),
                job.dir.display()
            ))
        })
    }

    /// A thread that waits for the child's exit without reaping it and reports it.
    fn watch(&self, job: usize, pid: u32) {
        let tx = self.tx.clone();
        std::thread::spawn(move || {
            loop {
                // SAFETY: siginfo_t is plain data, filled in by waitid.
                let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
                let flags = libc::WEXITED | libc::WNOWAIT;
                // SAFETY: a valid pointer to `info`; WNOWAIT leaves the child to be reaped.
                let r = unsafe { libc::waitid(libc::P_PID, pid as libc::id_t, &mut info, flags) };
                if r == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::EINTR) {
                    break;
                }
            }
            let _ = tx.send(Event::Exited(job));
        });
    }
}

/// Asks every running run's world to stop: SIGINT, which a world takes as SIGTERM (and a
/// zombie, not reaped yet, ignores).
fn forward(running: &HashMap<usize, (Child, usize)>) {
    for (child, _) in running.values() {
        // SAFETY: kill on a child of ours that has not been reaped.
        unsafe {
            libc::kill(child.id() as i32, libc::SIGINT);
        }
    }
}

fn end_of(status: std::process::ExitStatus, stopping: bool) -> End {
    match (status.code(), status.signal()) {
        (Some(exit::INTERRUPTED), _) => End::Interrupted,
        (None, Some(_)) if stopping => End::Interrupted,
        (Some(code), _) => End::Exited(code),
        (None, Some(sig)) => End::Exited(128 + sig),
        (None, None) => End::Exited(exit::RUNTIME_FAULT),
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGINT => "interrupted (SIGINT)",
        libc::SIGTERM => "terminated (SIGTERM)",
        _ => "signal",
    }
}
