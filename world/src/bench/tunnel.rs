//! (f) Across hosts (feature `tunnel`): two iceoryx2 domains of this machine joined by two
//! `lbcs-world link` processes, iceoryx2's Zenoh link tunnel over TCP on loopback. Measured:
//! the tunnel's one-way floor (the event-driven ping-pong of (a) with the peer in the other
//! domain) and the lockstep round of the K = 2 null-controller run with agent `blue` in the
//! other domain, next to the same run on one host.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lbcs::error::{Failure, exit};
use serde::Serialize;

use super::common::{Spawned, world_exe};
use super::runs::{self, Lockstep};
use super::stats::Latency;

/// How long a link may take to open its Zenoh session.
const LINK_START: Duration = Duration::from_secs(20);

#[derive(Debug, Clone, Serialize)]
pub struct AcrossHosts {
    pub transport: &'static str,
    /// One-way latency through the tunnel: half the round trip of an event-driven ping-pong.
    pub floor: Latency,
    /// The lockstep round of the K = 2 null-controller run, one agent in each domain.
    pub round: Lockstep,
}

/// Both measurements, each in its own domains `a` and `b` of `<id>`.
pub fn measure(
    floor_id: &str,
    round_id: &str,
    floor_trips: usize,
    t_end: f64,
    scratch: &Path,
) -> Result<AcrossHosts, Failure> {
    Ok(AcrossHosts {
        transport: "Zenoh 1.9.0 over TCP on loopback, iceoryx2-link-tunnel 0.10.0",
        floor: floor(floor_id, floor_trips, scratch)?,
        round: round(round_id, t_end, scratch)?,
    })
}

fn floor(run_id: &str, trips: usize, scratch: &Path) -> Result<Latency, Failure> {
    let mut links = Links::start(run_id, &["--bench-floor".into()], scratch)?;
    let latency = super::floor::measure_across_tunnel(run_id, trips);
    // The floor links relay until told to stop.
    let stopped = links.terminate();
    let latency = latency.map_err(|e| links.explain(e))?;
    stopped?;
    Ok(latency)
}

fn round(run_id: &str, t_end: f64, scratch: &Path) -> Result<Lockstep, Failure> {
    let dir = scratch.join(run_id);
    let file = runs::null_controller_scenario(&dir, 2)?;
    let scenario = file.display().to_string();
    let mut links = Links::start(
        run_id,
        &[scenario, "--linger-ms".into(), "500".into()],
        scratch,
    )?;
    // Left to the scheduler, as the one-host row it stands beside.
    let mut world = runs::null_controller_run(
        run_id,
        &file,
        t_end,
        crate::placement::Placement::Scheduler,
        &dir,
    )?;
    // It prints the command line for the remote agent, which the bench starts itself.
    let world_log = dir.join("world.log");
    world
        .args(["--domain", "a", "--remote", "blue"])
        .stderr(log_file(&world_log)?);
    let mut world = Spawned::spawn(world, &[])?;
    let agent_log = dir.join("agent-blue.log");
    let mut agent = Command::new(crate::children::sibling_binary("lbcs-agent"));
    agent
        .args(["--run", run_id, "--swarm", "blue", "--domain", "b", "-q"])
        .arg("--null-controller")
        .arg(format!(
            "--round-times={}",
            dir.join("agent-1.laps").display()
        ))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log_file(&agent_log)?);
    let mut agent = Spawned::spawn(agent, &[])?;
    let world_status = world.wait()?;
    // Exit 1 is the null controller's failed verdict: its swarms never reach their targets.
    if !matches!(world_status.and_then(|s| s.code()), Some(0 | 1)) {
        // A world that failed may not have sent the stop command the links wait for.
        let _ = links.terminate();
        let _ = agent.terminate();
        return Err(links.explain(Failure::runtime(format!(
            "bench: the null-controller run across the tunnel ended with {world_status:?}\n{}\n{}",
            tail(&world_log),
            tail(&agent_log)
        ))));
    }
    let agent_status = agent.wait()?;
    links.wait()?;
    if !agent_status.is_some_and(|s| s.success()) {
        return Err(Failure::runtime(format!(
            "bench: agent blue across the tunnel ended with {agent_status:?}\n{}",
            tail(&agent_log)
        )));
    }
    let result = runs::null_controller_result(&dir, 2, false, false);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn log_file(path: &Path) -> Result<std::fs::File, Failure> {
    std::fs::File::create(path).map_err(|e| lbcs::error::io_failure("create", path, e))
}

/// The last lines of a log, for an error message.
fn tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    format!(
        "--- {} ---\n{}",
        path.display(),
        lines[lines.len().saturating_sub(15)..].join("\n")
    )
}

/// The two links of a measurement: domain `a` listens on a loopback port, `b` connects.
struct Links {
    procs: Vec<Spawned>,
    logs: Vec<PathBuf>,
}

impl Links {
    fn start(run_id: &str, extra: &[String], scratch: &Path) -> Result<Self, Failure> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .map_err(|e| Failure::runtime(format!("bench: no free loopback port: {e}")))?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut links = Links {
            procs: Vec::new(),
            logs: Vec::new(),
        };
        for (domain, flag) in [("a", "--listen"), ("b", "--connect")] {
            let log = scratch.join(format!("{run_id}-link-{domain}.log"));
            let mut cmd = Command::new(world_exe()?);
            cmd.args([
                "link", "--run-id", run_id, "--domain", domain, flag, &endpoint,
            ])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log_file(&log)?);
            links.procs.push(Spawned::spawn(cmd, &[])?);
            links.logs.push(log);
            // B connects once A listens: a failed first connect is retried only after a second.
            links.wait_until_relaying()?;
        }
        Ok(links)
    }

    fn wait_until_relaying(&mut self) -> Result<(), Failure> {
        let (Some(log), Some(link)) = (self.logs.last(), self.procs.last_mut()) else {
            return Ok(());
        };
        let until = Instant::now() + LINK_START;
        while !std::fs::read_to_string(log)
            .unwrap_or_default()
            .contains("relaying")
        {
            link.check_alive()
                .map_err(|e| Failure::runtime(format!("{}\n{}", e.message, tail(log))))?;
            if Instant::now() >= until {
                return Err(Failure::runtime(format!(
                    "bench: a link did not open its Zenoh session in {} s\n{}",
                    LINK_START.as_secs(),
                    tail(log)
                )));
            }
            // A log file has no wake-up to wait on; the session opens within a second.
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(())
    }

    /// The links of a run leave by themselves after its stop command, with exit 0.
    fn wait(&mut self) -> Result<(), Failure> {
        self.check_each(|p| p.wait(), &[exit::OK])
    }

    /// Ends links that relay until told (SIGTERM: exit 130).
    fn terminate(&mut self) -> Result<(), Failure> {
        self.check_each(|p| p.terminate(), &[exit::OK, exit::INTERRUPTED])
    }

    fn check_each(
        &mut self,
        end: impl Fn(&mut Spawned) -> Result<Option<std::process::ExitStatus>, Failure>,
        accepted: &[i32],
    ) -> Result<(), Failure> {
        let mut failed = Vec::new();
        for (p, log) in self.procs.iter_mut().zip(&self.logs) {
            match end(p)? {
                Some(s) if !s.code().is_some_and(|c| accepted.contains(&c)) => {
                    failed.push(format!("a link ended with {s}\n{}", tail(log)));
                }
                _ => {}
            }
        }
        if failed.is_empty() {
            Ok(())
        } else {
            Err(Failure::runtime(format!("bench: {}", failed.join("\n"))))
        }
    }

    /// `f` with the ends of the links' logs appended.
    fn explain(&self, f: Failure) -> Failure {
        let logs: Vec<String> = self.logs.iter().map(|l| tail(l)).collect();
        Failure {
            code: f.code,
            message: format!("{}\n{}", f.message, logs.join("\n")),
        }
    }
}

impl Drop for Links {
    /// On an early return: an orderly end, so that the links' domains are left clean.
    fn drop(&mut self) {
        let _ = self.terminate();
    }
}
