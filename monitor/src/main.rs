//! lbcs-monitor: follows a distributed run from shared memory. It logs every step from what
//! the agents publish about it — T, S and the collision-set minima of each swarm in the state
//! headers, the velocities in the payload — in O(N) per step, the same bits as evaluating the
//! model (it evaluates the O(N²) model itself only for a step no agent evaluates: the last),
//! writes the run directory's logs, reports violations, and tells the world how far it has
//! logged so the agents never run more than a window ahead of it.

mod plot;
mod watch;

use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use clap::Parser;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::integrate::{self, AdaptiveClock, Integrator, TrialEnd};
use lbcs::join;
use lbcs::model::{Evaluation, Model, SwarmEval, SwarmPositions, lyapunov_from_parts};
use lbcs::protocol::{
    LAYOUT_HASH, PROGRESS_ABORT, PROGRESS_FINISHED, PROGRESS_READY, Phase, Progress, StateHeader,
    StopReason,
};
use lbcs::rundir::files::SUMMARY_JSON;
use lbcs::rundir::{Outcome, ResumePoint, RunEnd, RunLog, write_json};
use lbcs::transport::{self, Participant, StateQos};
use serde_json::json;

#[derive(Parser, Debug)]
#[command(
    name = "lbcs-monitor",
    version,
    about = "Logs L(x) and checks the collision sets of a distributed lbcs run (spawned by lbcs-world)",
    subcommand_negates_reqs = true,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Sub>,
    /// Run id (lbcs-world prints it; it selects the run's iceoryx2 domain).
    #[arg(long, required = true)]
    run: Option<String>,
    /// Run directory to write.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// This host's iceoryx2 domain in a run spread over several hosts (see `lbcs-world link`).
    #[arg(long)]
    domain: Option<String>,
    /// How long to wait for the run's world to answer, in milliseconds.
    #[arg(long, default_value_t = 10_000)]
    join_timeout_ms: u64,
    /// Rejoin a run in progress after a lost monitor: keep its logs up to their last whole
    /// step and go on from shared memory (the world passes this when it restarts a monitor).
    #[arg(long)]
    resume: bool,
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
    #[arg(short, long, action = clap::ArgAction::Count)]
    quiet: u8,
}

#[derive(clap::Subcommand, Debug)]
enum Sub {
    /// Redraw the plots of a run directory from its files alone.
    Plot {
        /// The run directory.
        dir: PathBuf,
    },
    /// Show a live status line of a run in progress (read-only); without RUN_ID, list the
    /// runs in progress.
    Watch {
        /// Run id, as `lbcs-world run` prints it (or `watch` lists it).
        run_id: Option<String>,
        /// Refresh period of the status line, in milliseconds.
        #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(10..=60_000))]
        interval_ms: u64,
        /// How long to wait for the run to answer, in milliseconds.
        #[arg(long, default_value_t = 2_000)]
        join_timeout_ms: u64,
        /// Print one status line and exit.
        #[arg(long)]
        once: bool,
    },
}

fn main() {
    let cli = Cli::parse();
    lbcs::cli::init_logging(cli.verbose, cli.quiet);
    let result = match (&cli.command, &cli.run, &cli.out) {
        (Some(Sub::Plot { dir }), _, _) => plot::render(dir).map(|files| {
            lbcs::cli::print_stdout(&format!(
                "wrote {} in {}\n",
                files.join(", "),
                dir.display()
            ));
            exit::OK
        }),
        (
            Some(Sub::Watch {
                run_id,
                interval_ms,
                join_timeout_ms,
                once,
            }),
            _,
            _,
        ) => watch::watch(&watch::WatchArgs {
            run_id: run_id.clone(),
            interval: Duration::from_millis(*interval_ms),
            join_timeout: Duration::from_millis(*join_timeout_ms),
            once: *once,
        }),
        (None, Some(run_id), Some(out)) => run(
            run_id,
            cli.domain.as_deref(),
            out,
            cli.join_timeout_ms,
            cli.resume,
        ),
        _ => Err(Failure::bad_input(
            "error: give --run and --out, or the `plot` subcommand",
        )),
    };
    lbcs::cli::exit_with(result);
}

fn run(
    run_id: &str,
    domain: Option<&str>,
    out: &std::path::Path,
    join_timeout_ms: u64,
    resume: bool,
) -> CommandResult {
    let node = Participant::start(run_id, domain, transport::MONITOR_NODE)?;
    let (mut world, r) = join::join(&node, Duration::from_millis(join_timeout_ms), None)?;
    let swarms = r.model.swarm_count();
    let qos = StateQos::of(&r);
    let mut services = Vec::new();
    let mut subs: Vec<transport::StateSubscriber> = Vec::new();
    for k in 0..swarms {
        let svc = node.state_service(k, qos)?;
        subs.push(
            svc.subscriber_builder()
                // A resuming monitor reads up to a window and a step back from history.
                .buffer_size(qos.history())
                .create()
                .map_err(|e| Failure::runtime(format!("cannot subscribe to swarm {k}: {e:?}")))?,
        );
        services.push(svc);
    }
    let progress_service = node.progress_service()?;
    let progress_pub = progress_service.publisher_builder().create().map_err(|e| {
        Failure::runtime(format!(
            "cannot publish progress (is another monitor attached?): {e:?}"
        ))
    })?;
    // Across hosts a resumed monitor gets a remote agent's history only once that agent's link
    // sends again: it asks the agents to send their latest state again (see below).
    let mut agents = Vec::new();
    if resume && node.is_spread_over_hosts() {
        for k in 0..swarms {
            let events = node.event_service(&transport::names::agent_events(k))?;
            agents.push((node.notifier(&events, transport::Bell::Agent(k))?, events));
        }
    }
    let mut resend_requests = join::ResendRequests::default();
    let own_events = node.event_service(transport::names::MONITOR_EVENTS)?;
    let inbox = node.inbox(&own_events, transport::Bell::Monitor)?;
    let guard = inbox.attach()?;

    let method = r.scenario.time.integrator;
    let (mut log, resume_at) = if resume {
        RunLog::resume(out, &r)?
    } else {
        (RunLog::create(out, &r)?, ResumePoint::default())
    };
    let first_step = resume_at.first_step;
    let dt = r.scenario.time.dt;
    let per = integrate::rounds_per_step(method);
    let mut adaptive = (method == Integrator::Dopri5).then(|| {
        let time = &r.scenario.time;
        AdaptiveClock::new(time.dt, time.t_end, time.rtol, time.atol)
    });
    let first_round = match adaptive.as_mut() {
        // The step controller replays the logged trials and begins the next one, whose end
        // is the label to read again.
        Some(clock) if first_step > 0 => {
            for row in &resume_at.trials {
                clock.begin_trial().map_err(Failure::runtime)?;
                clock.end_trial_norm(row.error);
            }
            clock.begin_trial().map_err(Failure::runtime)?;
            (clock.trials() + 1) * per
        }
        _ => first_step * per,
    };
    let mut progress = Progress {
        layout_hash: LAYOUT_HASH,
        next_round: first_round,
        step: first_step.saturating_sub(1),
        t: 0.0,
        lyapunov: f64::NAN,
        gap: f64::NAN,
        violations: 0,
        flags: PROGRESS_READY,
        pid: std::process::id(),
    };
    let _ = progress_pub.send_copy(progress);
    world.notify_world();

    let mut positions: Vec<SwarmPositions> = r.start.clone();
    // The velocities of the sample that carries the evaluation of the step being logged.
    let mut velocities: Vec<SwarmPositions> = r
        .start
        .iter()
        .map(|p| SwarmPositions::zeros(p.len()))
        .collect();
    let mut have: Vec<Option<StateHeader>> = vec![None; swarms];
    // A step whose evaluation arrives with the next label (the headers of label r + 1 carry
    // what the agents computed at the positions of label r): its step, t and positions.
    let mut pending: Option<(u64, f64)> = None;
    let mut pending_positions: Vec<SwarmPositions> = r.start.clone();
    // Why the run must stop when it is not a violation (a dopri5 step size underflow).
    let mut abort_reason = String::new();
    let mut stop_reason = None;
    let mut terminated = false;
    let mut notified = progress;
    let mut announced = std::time::Instant::now();
    loop {
        // Log every round that all swarms have published, in order.
        let before = progress;
        if progress.flags & (PROGRESS_ABORT | PROGRESS_FINISHED) == 0 {
            loop {
                let label = progress.next_round;
                let step_start = label.is_multiple_of(per);
                // A dopri5 step end (label > 0) carries the evaluation at its own positions:
                // its velocities are k7, computed there in stage 6.
                let carries_own = adaptive.is_some() && step_start && label > 0;
                let want_velocities = pending.is_some() || carries_own;
                for (k, got) in have.iter_mut().enumerate() {
                    if got.is_none() {
                        let (pos, vel) = (&mut positions[k], &mut velocities[k]);
                        *got = transport::receive_label_with(&subs[k], k, label, |_, payload| {
                            // Only step starts are logged: other stages need no copy.
                            if step_start {
                                transport::positions_from(payload, pos);
                            }
                            if want_velocities {
                                transport::velocities_from(payload, vel);
                            }
                        })?;
                    }
                }
                if !have.iter().all(Option::is_some) {
                    break;
                }
                let headers: Vec<StateHeader> = have.iter().flatten().copied().collect();
                have.fill(None);
                if let Some((step, t)) = pending.take() {
                    let eval = from_headers(&r.model, &pending_positions, &headers, &velocities);
                    if log_step(&mut log, &mut progress, step, t, &pending_positions, &eval)? {
                        // The violation belongs to the previous label: stop there, as when
                        // the evaluation was the monitor's own.
                        progress.next_round = label;
                        break;
                    }
                }
                let errors = headers.iter().map(|h| h.error);
                // The step this label completes, if any, by the same rules as the agents.
                let logged = if !step_start {
                    None
                } else if let Some(clock) = adaptive.as_mut() {
                    let end = if label == 0 {
                        Some((0, 0.0))
                    } else {
                        let (end, row) = clock.end_trial_logged(errors);
                        log.log_trial(&row)?;
                        match end {
                            TrialEnd::Accepted { step, t } => Some((step, t)),
                            TrialEnd::Rejected => None,
                        }
                    };
                    if end.is_some_and(|(s, _)| s > 0) && clock.finished() {
                        progress.flags |= PROGRESS_FINISHED;
                    } else if let Err(why) = clock.begin_trial() {
                        abort_reason = why;
                    }
                    end
                } else {
                    let step = label / per;
                    Some((step, integrate::step_time(step, dt)))
                };
                let last_fixed = adaptive.is_none()
                    && label >= world.clock.final_round
                    && world.clock.final_round > 0;
                if let Some((step, t)) = logged {
                    let aborted = if carries_own {
                        let eval = from_headers(&r.model, &positions, &headers, &velocities);
                        log_step(&mut log, &mut progress, step, t, &positions, &eval)?
                    } else if last_fixed || !abort_reason.is_empty() {
                        // No agent evaluates these positions (the run ends here): the one
                        // full evaluation of the run in the monitor.
                        let eval = r.model.evaluate(&positions);
                        log_step(&mut log, &mut progress, step, t, &positions, &eval)?
                    } else {
                        pending = Some((step, t));
                        std::mem::swap(&mut positions, &mut pending_positions);
                        false
                    };
                    if aborted {
                        // A violation outranks whatever the step controller said next.
                        abort_reason.clear();
                    }
                }
                if !abort_reason.is_empty() {
                    progress.flags |= PROGRESS_ABORT;
                }
                progress.next_round = label + 1;
                if last_fixed && progress.flags & PROGRESS_ABORT == 0 {
                    progress.flags |= PROGRESS_FINISHED;
                }
                if progress.flags & (PROGRESS_ABORT | PROGRESS_FINISHED) != 0 {
                    break;
                }
            }
        }
        if progress != before {
            // The world moves the horizon from this progress, but waking it for every few
            // rounds logged would put it (and its wake-ups) on the agents' critical path. It
            // needs a wake when half a window more is logged, when the monitor has caught
            // up with the horizon (agents wait there), or when a flag changed.
            let half_window = u64::from(world.clock.window / 2).max(1);
            if progress.flags != notified.flags
                || progress.next_round >= notified.next_round + half_window
                || progress.next_round > world.clock.horizon
            {
                // A published progress lets the agents run a window past it, so the logs
                // must be in their files up to it first: a restarted monitor logs on from the
                // states still in shared memory, which reach back only about a window.
                log.flush()?;
                let _ = progress_pub.send_copy(progress);
                world.notify_world();
                notified = progress;
            }
        }
        let clock = world.poll()?;
        match Phase::from_u32(clock.phase) {
            Phase::Stop => {
                stop_reason = Some(StopReason::from_u32(clock.stop_reason));
                break;
            }
            // No history crosses a link between hosts: say again that this monitor is ready
            // until the world starts the run.
            Phase::Joining
                if node.is_spread_over_hosts() && announced.elapsed() >= join::ANNOUNCE_PERIOD =>
            {
                let _ = progress_pub.send_copy(progress);
                world.notify_world();
                announced = std::time::Instant::now();
            }
            _ => {}
        }
        if progress.next_round == first_round {
            resend_requests.ask(
                agents
                    .iter()
                    .zip(&have)
                    .filter(|(_, got)| got.is_none())
                    .map(|((notifier, _), _)| notifier),
            );
        }
        match world.wait(&inbox, &guard) {
            Ok(_) => {}
            Err(f) if f.code == exit::INTERRUPTED => {
                terminated = true;
                break;
            }
            Err(f) if f.code == exit::RUNTIME_FAULT => {
                let _ = log.event(&json!({"kind": "world_lost", "message": f.message}));
                break;
            }
            Err(f) => return Err(f),
        }
    }

    if let Some((step, t)) = pending.take() {
        // Stopped before the next label arrived: evaluate the last step received here.
        let eval = r.model.evaluate(&pending_positions);
        log_step(&mut log, &mut progress, step, t, &pending_positions, &eval)?;
        log.flush()?;
    }
    let clock = world.clock;
    let (outcome, reason) = match stop_reason {
        Some(StopReason::Finished) => (Outcome::Finished, String::new()),
        Some(StopReason::Aborted) => (Outcome::Aborted, abort_reason),
        Some(StopReason::Faulted) => (
            Outcome::Faulted,
            "the world stopped the run after a fault".to_string(),
        ),
        Some(StopReason::Interrupted) => (Outcome::Interrupted, "interrupted".to_string()),
        None if terminated => (
            Outcome::Interrupted,
            "the monitor was terminated".to_string(),
        ),
        None => (Outcome::Faulted, "the world disappeared".to_string()),
    };
    let now_ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let wall_s = now_ns.saturating_sub(clock.started_unix_ns) as f64 * 1e-9;
    let rounds = progress.next_round.saturating_sub(1);
    let summary = log.finish(RunEnd {
        outcome,
        reason,
        mode: "run".into(),
        integrator: method.name().into(),
        dt,
        rounds,
        wall_s,
        accepted_steps: adaptive.as_ref().map_or(progress.step, |c| c.accepted),
        rejected_steps: adaptive.as_ref().map_or(0, |c| c.rejected),
        restarts: u64::from(clock.restarts),
        faults: u64::from(clock.faults),
    })?;
    write_json(&out.join(SUMMARY_JSON), &summary)?;
    drop(services);
    if let Err(f) = plot::render(out) {
        tracing::warn!("{}", f.message);
    }
    Ok(if terminated {
        exit::INTERRUPTED
    } else {
        exit::OK
    })
}

/// Logs one step and records it in the progress the world follows; true when the step's
/// violation aborts the run.
fn log_step(
    log: &mut RunLog,
    progress: &mut Progress,
    step: u64,
    t: f64,
    positions: &[SwarmPositions],
    eval: &Evaluation,
) -> Result<bool, Failure> {
    let check = log.log_step(step, t, positions, eval)?;
    progress.step = step;
    progress.t = t;
    progress.lyapunov = eval.lyapunov;
    progress.gap = eval.gap_q.min(eval.gap_w).min(eval.gap_o);
    if check.violation {
        progress.violations += 1;
    }
    if check.abort {
        progress.flags |= PROGRESS_ABORT;
        // A violation outranks whatever the step controller said next.
        progress.flags &= !PROGRESS_FINISHED;
    }
    Ok(check.abort)
}

/// The evaluation at `positions` from what the agents published about it: every swarm's
/// T, S and collision-set minima in the headers, its velocities in the payload. O(N), and the
/// same bits as [`lbcs::model::Model::evaluate`]: the same `SwarmEval`s, folded in the same
/// order (L by `lyapunov_from_parts`). Gradients are not logged, so they are left empty.
fn from_headers(
    model: &Model,
    positions: &[SwarmPositions],
    headers: &[StateHeader],
    velocities: &[SwarmPositions],
) -> Evaluation {
    let swarms: Vec<SwarmEval> = headers
        .iter()
        .enumerate()
        .map(|(k, h)| h.previous_eval(model.centre(k, &positions[k]).centroid))
        .collect();
    let fold = |f: fn(&SwarmEval) -> f64| swarms.iter().map(f).fold(f64::INFINITY, f64::min);
    Evaluation {
        lyapunov: lyapunov_from_parts(&model.swarms, &swarms),
        min_q: fold(|s| s.min_q),
        min_w: fold(|s| s.min_w),
        min_o: fold(|s| s.min_o),
        gap_q: fold(|s| s.gap_q),
        gap_w: fold(|s| s.gap_w),
        gap_o: fold(|s| s.gap_o),
        swarms,
        gradients: Vec::new(),
        velocities: velocities.to_vec(),
    }
}
