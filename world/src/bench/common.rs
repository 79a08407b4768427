//! What the bench's parts share: a peer's arguments and process, the CPU count, the laps of
//! a peer's rounds, the payload results.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use lbcs::error::Failure;
use lbcs::model::SwarmPositions;
use serde::Serialize;

use super::stats::{Lap, LapSplit, Latency};

/// The hidden `lbcs-world bench-peer`: the other process of a measurement.
#[derive(clap::Args, Debug)]
pub struct PeerArgs {
    /// floor-event | floor-busy | lbcs | uds | futex | barrier
    #[arg(long)]
    pub kind: String,
    #[arg(long)]
    pub run_id: String,
    #[arg(long, default_value_t = 0)]
    pub index: usize,
    #[arg(long, default_value_t = 2)]
    pub swarms: usize,
    #[arg(long, default_value_t = 8)]
    pub individuals: usize,
    #[arg(long)]
    pub rounds: usize,
    /// Where to write the laps (ns, one per line).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Pin this process to one CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// The peer's domain, when it answers across the tunnel (floor-event only).
    #[arg(long)]
    pub domain: Option<String>,
    /// `PEER:FD`: the baseline's socket to that peer (repeatable).
    #[arg(long = "fd", value_parser = parse_fd)]
    pub fds: Vec<(usize, i32)>,
}

fn parse_fd(s: &str) -> Result<(usize, i32), String> {
    let (a, b) = s.split_once(':').ok_or("expected PEER:FD")?;
    Ok((
        a.parse().map_err(|e| format!("{e}"))?,
        b.parse().map_err(|e| format!("{e}"))?,
    ))
}

impl PeerArgs {
    pub fn out_file(&self) -> Result<PathBuf, Failure> {
        self.out
            .clone()
            .ok_or_else(|| Failure::bad_input("error: flag `--out`: the peer needs a file"))
    }
}

/// A bench peer process, killed if the bench gives up on it.
#[derive(Debug)]
pub struct Spawned {
    child: Option<Child>,
}

impl Spawned {
    pub fn peer(args: &[String]) -> Result<Self, Failure> {
        Self::peer_with_fds(args, &[])
    }

    /// Starts `lbcs-world bench-peer ARGS` with each `(fd, target)` of `fds` at `target`.
    pub fn peer_with_fds(args: &[String], fds: &[(i32, i32)]) -> Result<Self, Failure> {
        let mut cmd = Command::new(world_exe()?);
        cmd.arg("bench-peer")
            .args(args)
            .arg("-q")
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        Self::spawn(cmd, fds)
    }

    /// Starts `cmd` with each `(fd, target)` of `fds` at `target`.
    /// A descriptor placed at [`lbcs::doorbell::INHERITED_FD`] is the run's doorbell page, and
    /// the process is told so.
    pub fn spawn(mut cmd: Command, fds: &[(i32, i32)]) -> Result<Self, Failure> {
        // A peer must not outlive the bench, however the bench ends.
        crate::children::guard_child(&mut cmd, fds, crate::children::OrphanGuard::Kill);
        let child = cmd.spawn().map_err(|e| {
            Failure::runtime(format!(
                "bench: cannot start {}: {e}",
                cmd.get_program().to_string_lossy()
            ))
        })?;
        Ok(Spawned { child: Some(child) })
    }

    /// Waits for the end; the exit status (`None` if it was already reaped).
    pub fn wait(&mut self) -> Result<Option<std::process::ExitStatus>, Failure> {
        match self.child.take() {
            Some(mut c) => c
                .wait()
                .map(Some)
                .map_err(|e| Failure::runtime(format!("bench: waiting for a process: {e}"))),
            None => Ok(None),
        }
    }

    /// Asks the process to end (SIGTERM) and waits for it.
    #[cfg(feature = "tunnel")]
    pub fn terminate(&mut self) -> Result<Option<std::process::ExitStatus>, Failure> {
        if let Some(c) = &self.child
            && let Ok(pid) = i32::try_from(c.id())
        {
            // SAFETY: kill with a pid of our own unreaped child and a valid signal.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
        }
        self.wait()
    }

    pub fn check_alive(&mut self) -> Result<(), Failure> {
        if let Some(c) = self.child.as_mut()
            && let Ok(Some(s)) = c.try_wait()
        {
            self.child = None;
            return Err(Failure::runtime(format!("bench: a peer ended early ({s})")));
        }
        Ok(())
    }

    pub fn wait_ok(&mut self) -> Result<(), Failure> {
        match self.wait()? {
            Some(s) if !s.success() => Err(Failure::runtime(format!("bench: a peer failed ({s})"))),
            _ => Ok(()),
        }
    }
}

impl Drop for Spawned {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub fn world_exe() -> Result<PathBuf, Failure> {
    std::env::current_exe()
        .map_err(|e| Failure::runtime(format!("bench: cannot find lbcs-world itself: {e}")))
}

pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

#[derive(Debug, Clone, Serialize)]
pub struct PayloadPoint {
    pub individuals_per_swarm: usize,
    pub bytes_per_state: usize,
    pub rounds: usize,
    #[serde(flatten)]
    pub over: Transports,
    /// Baseline median over lbcs median.
    pub speedup: f64,
    /// Baseline mean over lbcs mean: the ratio of the rates.
    pub speedup_mean: f64,
}

/// One exchange measured over each transport, with how its rounds split.
#[derive(Debug, Clone, Serialize)]
pub struct Transports {
    pub lbcs: Latency,
    pub uds: Latency,
    /// The cheapest event-driven exchange of the same states (see `futex`).
    pub futex: Latency,
    pub splits: Splits,
}

/// How each transport's rounds split between those that slept and those that did not.
#[derive(Debug, Clone, Serialize)]
pub struct Splits {
    pub lbcs: LapSplit,
    pub uds: LapSplit,
    pub futex: LapSplit,
}

/// Start positions on a grid 3 apart, one row block per swarm (only their bytes matter).
pub fn grid(k: usize, n: usize) -> SwarmPositions {
    let side = (n as f64).sqrt().ceil() as usize;
    let mut p = SwarmPositions::zeros(n);
    for i in 0..n {
        p.xs[i] = 3.0 * (i % side) as f64;
        p.ys[i] = 3.0 * (i / side + k * (side + 2)) as f64;
    }
    p
}

/// Runs rounds 0 to `rounds` of a peer, each returning whether it slept; the laps, each the
/// time from the start of one round to the start of the next (from publication to
/// publication) and whether that round slept.
pub fn time_rounds(
    rounds: usize,
    mut round: impl FnMut(u64) -> Result<bool, Failure>,
) -> Result<Vec<Lap>, Failure> {
    let mut laps = Vec::with_capacity(rounds);
    let mut last = Instant::now();
    let mut slept = false;
    for r in 0..=rounds as u64 {
        let now = Instant::now();
        if r > 0 {
            laps.push(Lap {
                ns: now.duration_since(last).as_nanos() as u64,
                slept,
            });
        }
        last = now;
        slept = round(r)?;
    }
    Ok(laps)
}

/// One lap per line: nanoseconds, and 1 if its round slept, else 0 (see `stats::read_laps`).
pub fn write_laps(path: &Path, laps: &[Lap]) -> Result<(), Failure> {
    let text: String = laps
        .iter()
        .map(|l| format!("{} {}\n", l.ns, u8::from(l.slept)))
        .collect();
    std::fs::write(path, text).map_err(|e| lbcs::error::io_failure("write", path, e))
}
