//! `lbcs-monitor watch`: a read-only view of runs in progress. Without a run id it lists the
//! runs; with one it attaches to that run's domain and prints a status line until the run
//! stops. It only subscribes (to the clock, the monitor's progress and the swarm states, each
//! with a one-sample buffer and safe overflow), so it can neither slow the run nor change it.
//! Either way it first cleans up after runs whose world is gone, as `lbcs-world clean` does
//! (never touching a run that is alive).

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeWaitFailure;
use iceoryx2::port::subscriber::Subscriber;
use lbcs::error::{CommandResult, Context, Failure, exit};
use lbcs::join::{self, WorldLink};
use lbcs::protocol::{Clock, Phase, Progress, StopReason};
use lbcs::runs;
use lbcs::scenario::Resolved;
use lbcs::transport::{
    self, Participant, ProgressService, StateQos, StateService, StateSubscriber, Svc, cleanup,
};

pub struct WatchArgs {
    pub run_id: Option<String>,
    pub interval: Duration,
    pub join_timeout: Duration,
    pub once: bool,
}

pub fn watch(args: &WatchArgs) -> CommandResult {
    // A watcher looks at the registry anyway: it cleans up after the runs whose world is gone
    // (see `lbcs::transport::cleanup`), so that their entries and domains do not linger.
    for dead in cleanup::dead_runs(cleanup::Mode::Remove).removed {
        tracing::info!("cleaned up after {dead}");
    }
    match &args.run_id {
        None => {
            lbcs::cli::print_stdout(&list_text(&runs::list()));
            Ok(exit::OK)
        }
        Some(run_id) => attach(run_id, args),
    }
}

fn list_text(list: &[runs::RunEntry]) -> String {
    if list.is_empty() {
        return format!(
            "no runs in progress (looked in {})\n",
            runs::registry_dir().display()
        );
    }
    let width = list
        .iter()
        .map(|r| r.run_id.len())
        .max()
        .unwrap_or(6)
        .max(6);
    let mut out = format!(
        "{:width$}  {:>8}  {:>6}  {:>11}  {:20}  OUT\n",
        "RUN ID", "PID", "SWARMS", "INDIVIDUALS", "STARTED"
    );
    for r in list {
        out.push_str(&format!(
            "{:width$}  {:>8}  {:>6}  {:>11}  {:20}  {}\n",
            r.run_id,
            r.world_pid,
            r.swarms,
            r.individuals,
            r.started,
            r.out.display()
        ));
    }
    out.push_str("attach with: lbcs-monitor watch RUN_ID\n");
    out
}

fn attach(run_id: &str, args: &WatchArgs) -> CommandResult {
    let mut me = Participant::start(run_id, None, &format!("lbcs-watch-{}", std::process::id()))?;
    let (mut world, r) = join_run(&mut me, run_id, args.join_timeout)?;
    let view = View::open(&me, &r)?;
    let names: Vec<&str> = r.scenario.swarm.iter().map(|s| s.name.as_str()).collect();
    let tty = std::io::stdout().is_terminal();
    let mut status = Status {
        rounds: vec![None; view.states.len()],
        progress: None,
        rate: RoundRate::default(),
    };
    eprintln!(
        "watching run {run_id}: scenario `{}`, {} swarm(s), t_end {}",
        r.scenario.name,
        view.states.len(),
        r.scenario.time.t_end
    );
    loop {
        let clock = world.poll()?;
        view.read_into(&mut status);
        let slowest = status.rounds.iter().flatten().min().copied();
        let rate = status.rate.update(slowest);
        let line = status.line(&clock, &names, r.scenario.time.t_end, rate);
        let shown = if tty {
            out(&format!("\r\x1b[2K{line}"))
        } else {
            out(&format!("{line}\n"))
        };
        if shown.is_err() {
            // The reader went away (`watch RUN | head`): nothing left to show.
            return Ok(exit::OK);
        }
        let phase = Phase::from_u32(clock.phase);
        if phase == Phase::Stop || args.once {
            end_line(tty);
            if phase == Phase::Stop {
                let _ = out(&format!("run {run_id} {}\n", how_it_stopped(&clock)));
            }
            return Ok(exit::OK);
        }
        if let Some(code) = wait(&me, run_id, args.interval, tty)? {
            return Ok(code);
        }
    }
}

/// Joins the run `run_id`, saying which runs there are when it is not one of them.
fn join_run(
    me: &mut Participant,
    run_id: &str,
    timeout: Duration,
) -> Result<(WorldLink, Resolved), Failure> {
    join::join(me, timeout, None).map_err(|f| {
        if f.code == exit::RUNTIME_FAULT && runs::find(run_id).is_none() {
            let known: Vec<String> = runs::list().into_iter().map(|r| r.run_id).collect();
            Failure::bad_input(format!(
                "error: no run `{run_id}` is in progress\n  fix: {}",
                if known.is_empty() {
                    "start one with `lbcs-world run`".to_string()
                } else {
                    format!("runs in progress: {}", known.join(", "))
                }
            ))
        } else {
            f
        }
    })
}

/// What the watcher subscribes to: every swarm's states and the monitor's progress, each with
/// a one-sample buffer. The services are kept only so that they live as long as their ports.
struct View {
    states: Vec<StateSubscriber>,
    progress: Subscriber<Svc, Progress, ()>,
    _state_services: Vec<StateService>,
    _progress_service: ProgressService,
}

impl View {
    fn open(me: &Participant, r: &Resolved) -> Result<View, Failure> {
        let qos = StateQos::of(r);
        let mut state_services = Vec::new();
        let mut states = Vec::new();
        for k in 0..r.model.swarm_count() {
            let svc = me.open_state_service(k, qos)?;
            states.push(
                svc.subscriber_builder()
                    .buffer_size(1)
                    .create()
                    .or_runtime_with(|| format!("cannot subscribe to swarm {k}"))?,
            );
            state_services.push(svc);
        }
        let progress_service = me.progress_service()?;
        let progress = progress_service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .or_runtime("cannot subscribe to the progress")?;
        Ok(View {
            states,
            progress,
            _state_services: state_services,
            _progress_service: progress_service,
        })
    }

    /// Takes in every sample that arrived: each swarm's latest round, the latest progress.
    fn read_into(&self, status: &mut Status) {
        for (sub, slot) in self.states.iter().zip(status.rounds.iter_mut()) {
            while let Ok(Some(s)) = sub.receive() {
                *slot = Some(s.user_header().round);
            }
        }
        while let Ok(Some(p)) = self.progress.receive() {
            status.progress = Some(*p.payload());
        }
    }
}

fn how_it_stopped(clock: &Clock) -> &'static str {
    match StopReason::from_u32(clock.stop_reason) {
        StopReason::Finished => "finished",
        StopReason::Aborted => "aborted on a violation",
        StopReason::Faulted => "stopped after a fault",
        StopReason::Interrupted => "interrupted",
    }
}

/// Waits for the next refresh: the code to exit with when the watcher was terminated, an
/// error when the run's world is gone.
fn wait(
    me: &Participant,
    run_id: &str,
    interval: Duration,
    tty: bool,
) -> Result<Option<i32>, Failure> {
    match me.node().wait(interval) {
        Err(NodeWaitFailure::TerminationRequest) => {
            end_line(tty);
            Ok(Some(exit::INTERRUPTED))
        }
        _ if !me.domain().node_alive(transport::WORLD_NODE) => {
            end_line(tty);
            Err(Failure::runtime(format!(
                "error: the world of run `{run_id}` is gone"
            )))
        }
        _ => Ok(None),
    }
}

/// Ends the status line of a terminal (elsewhere every status has a line of its own).
fn end_line(tty: bool) {
    if tty {
        let _ = out("\n");
    }
}

fn out(text: &str) -> std::io::Result<()> {
    let mut stdout = std::io::stdout().lock();
    stdout.write_all(text.as_bytes())?;
    stdout.flush()
}

struct Status {
    rounds: Vec<Option<u64>>,
    progress: Option<Progress>,
    rate: RoundRate,
}

impl Status {
    fn line(&self, clock: &Clock, names: &[&str], t_end: f64, rate: Option<f64>) -> String {
        let phase = match Phase::from_u32(clock.phase) {
            Phase::Joining => "joining",
            Phase::Running => "running",
            Phase::Stop => "stopped",
        };
        let mut line = format!("[{phase}]");
        match &self.progress {
            Some(p) if p.lyapunov.is_finite() || p.step > 0 => line.push_str(&format!(
                " t {:.2}/{t_end}  L {:.4e}  min gap {:.3}  violations {}",
                p.t, p.lyapunov, p.gap, p.violations
            )),
            _ => line.push_str(" t —"),
        }
        if let Some(rate) = rate {
            line.push_str(&format!("  {rate:.0} rounds/s"));
        }
        line.push_str("  rounds");
        for (name, round) in names.iter().zip(&self.rounds) {
            match round {
                Some(r) => line.push_str(&format!(" {name} {r}")),
                None => line.push_str(&format!(" {name} —")),
            }
        }
        line.push_str(&format!("/{}", clock.final_round));
        if clock.restarts > 0 || clock.faults > 0 {
            line.push_str(&format!(
                "  restarts {} faults {}",
                clock.restarts, clock.faults
            ));
        }
        line
    }
}

/// Rounds per second of the slowest agent, over the last second or so.
#[derive(Default)]
struct RoundRate {
    mark: Option<(Instant, u64)>,
    rate: Option<f64>,
}

impl RoundRate {
    fn update(&mut self, round: Option<u64>) -> Option<f64> {
        let Some(round) = round else {
            return self.rate;
        };
        let now = Instant::now();
        match self.mark {
            None => self.mark = Some((now, round)),
            Some((then, r0)) => {
                let dt = now.duration_since(then).as_secs_f64();
                if dt >= 0.5 {
                    self.rate = Some(round.saturating_sub(r0) as f64 / dt);
                    self.mark = Some((now, round));
                }
            }
        }
        self.rate
    }
}
