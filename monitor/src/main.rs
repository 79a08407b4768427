//! lbcs-monitor: follows a distributed run from shared memory. It recomputes L, the
//! collision-set minima and the velocities from the published positions (it does not trust
//! the agents' numbers), writes the run directory's logs, reports violations, and tells the
//! world how far it has logged so the agents never run more than a window ahead of it.

mod plot;
mod watch;

use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use clap::Parser;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::integrate::{self, AdaptiveClock, TrialEnd};
use lbcs::ipc::{self, StateQos};
use lbcs::join::{self, LIVENESS_PERIOD};
use lbcs::model::SwarmPositions;
use lbcs::rundir::{Outcome, RunEnd, RunLog, write_json};
use lbcs::scenario::Integrator;
use lbcs::wire::{
    LAYOUT_HASH, PROGRESS_ABORT, PROGRESS_FINISHED, PROGRESS_READY, Phase, Progress, StopReason,
};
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
        (None, Some(run_id), Some(out)) => run(run_id, out, cli.join_timeout_ms, cli.resume),
        _ => Err(Failure::bad_input(
            "error: give --run and --out, or the `plot` subcommand",
        )),
    };
    lbcs::cli::exit_with(result);
}

fn run(run_id: &str, out: &std::path::Path, join_timeout_ms: u64, resume: bool) -> CommandResult {
    lbcs::cli::private_files();
    ipc::validate_run_id(run_id)?;
    let cfg = ipc::config_for(run_id)?;
    let node = ipc::node(&cfg, ipc::MONITOR_NODE)?;
    let (mut world, r) = join::join(
        &node,
        &cfg,
        run_id,
        Duration::from_millis(join_timeout_ms),
        None,
    )?;
    let swarms = r.model.swarm_count();
    let qos = StateQos::of(&r);
    let mut services = Vec::new();
    let mut subs: Vec<ipc::StateSubscriber> = Vec::new();
    for k in 0..swarms {
        let svc = ipc::state_service(&node, k, qos)?;
        subs.push(
            svc.subscriber_builder()
                // A resuming monitor reads up to a window and a step back from history.
                .buffer_size(qos.history())
                .create()
                .map_err(|e| Failure::runtime(format!("cannot subscribe to swarm {k}: {e:?}")))?,
        );
        services.push(svc);
    }
    let progress_service = ipc::progress_service(&node)?;
    let progress_pub = progress_service.publisher_builder().create().map_err(|e| {
        Failure::runtime(format!(
            "cannot publish progress (is another monitor attached?): {e:?}"
        ))
    })?;
    let own_events = ipc::event_service(&node, ipc::names::MONITOR_EVENTS)?;
    let inbox = ipc::Inbox::new(&own_events)?;
    let guard = inbox.attach()?;

    let method = r.scenario.time.integrator;
    if resume && method == Integrator::Dopri5 {
        return Err(Failure::runtime(
            "error: a dopri5 monitor cannot resume a run in progress yet",
        ));
    }
    let (mut log, first_step) = if resume {
        RunLog::resume(out, &r)?
    } else {
        (RunLog::create(out, &r)?, 0)
    };
    let dt = r.scenario.time.dt;
    let per = integrate::rounds_per_step(method);
    let mut progress = Progress {
        layout_hash: LAYOUT_HASH,
        next_round: first_step * integrate::rounds_per_step(method),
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
    let mut have: Vec<Option<f64>> = vec![None; swarms];
    let mut adaptive = (method == Integrator::Dopri5).then(|| {
        let time = &r.scenario.time;
        AdaptiveClock::new(time.dt, time.t_end, time.rtol, time.atol)
    });
    // Why the run must stop when it is not a violation (a dopri5 step size underflow).
    let mut abort_reason = String::new();
    let mut stop_reason = None;
    let mut terminated = false;
    loop {
        // Log every round that all swarms have published, in order.
        let before = progress;
        if progress.flags & (PROGRESS_ABORT | PROGRESS_FINISHED) == 0 {
            loop {
                let label = progress.next_round;
                let step_start = label.is_multiple_of(per);
                for (k, got) in have.iter_mut().enumerate() {
                    if got.is_none() {
                        // Only step starts are logged: other stages need no copy.
                        let into = step_start.then_some(&mut positions[k]);
                        *got = ipc::receive_label(&subs[k], k, label, into)?.map(|h| h.error);
                    }
                }
                if !have.iter().all(Option::is_some) {
                    break;
                }
                let errors = have.iter().map(|e| e.unwrap_or(f64::NAN));
                // The step this label completes, if any, by the same rules as the agents.
                let logged = if !step_start {
                    None
                } else if let Some(clock) = adaptive.as_mut() {
                    let end = if label == 0 {
                        Some((0, 0.0))
                    } else {
                        match clock.end_trial(errors) {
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
                have.fill(None);
                if let Some((step, t)) = logged {
                    let eval = r.model.evaluate(&positions);
                    let check = log.log_step(step, t, &positions, &eval)?;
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
                        abort_reason.clear();
                    }
                }
                if !abort_reason.is_empty() {
                    progress.flags |= PROGRESS_ABORT;
                }
                progress.next_round = label + 1;
                if adaptive.is_none()
                    && label >= world.clock.final_round
                    && world.clock.final_round > 0
                {
                    progress.flags |= PROGRESS_FINISHED;
                }
                if progress.flags & (PROGRESS_ABORT | PROGRESS_FINISHED) != 0 {
                    break;
                }
            }
        }
        if progress != before {
            log.flush()?;
            let _ = progress_pub.send_copy(progress);
            world.notify_world();
        }
        let clock = world.poll()?;
        if Phase::from_u32(clock.phase) == Phase::Stop {
            stop_reason = Some(StopReason::from_u32(clock.stop_reason));
            break;
        }
        match inbox.wait(&guard, LIVENESS_PERIOD) {
            Ok(wake) => {
                if let Err(f) = world.check_wake(wake) {
                    terminated = f.code == exit::INTERRUPTED;
                    if !terminated {
                        let _ = log.event(&json!({"kind": "world_lost", "message": f.message}));
                    }
                    break;
                }
            }
            Err(f) => return Err(f),
        }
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
    write_json(&out.join("summary.json"), &summary)?;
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
