//! `lbcs-world bench` (DESIGN §9): the floor, the lockstep round, latency against payload
//! size against a copy-based baseline, and the model's steps per second, measured side by side
//! in one invocation; written as `bench.json`, `bench.md` and `latency.png`.
//!
//! Every measurement that uses shared memory runs in its own iceoryx2 domain
//! (`<run id>-<name>`), and the bench checks afterwards that each domain left nothing behind.

mod barrier;
mod common;
mod floor;
mod futex;
mod kscale;
mod monitor;
mod payload;
mod plot;
mod runs;
mod stats;
#[cfg(feature = "tunnel")]
mod tunnel;

use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

use lbcs::error::{CommandResult, Failure, exit};
use serde::Serialize;
use serde_json::json;

pub use common::PeerArgs;
use common::{PayloadPoint, Splits, Transports, cores};
use payload::{PeerCpus, Transport};
use stats::{LapSplit, Latency};

#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub quick: bool,
    pub out: PathBuf,
    /// Base of the run ids of the bench's domains; default `bench-<UTC time>-<pid>`.
    pub run_id: Option<String>,
    /// Keep the timeline of each lockstep row (`trace-<row>.json` in `out`).
    pub trace: bool,
}

pub fn peer(a: &PeerArgs) -> CommandResult {
    lbcs::cli::validate_run_id(&a.run_id)?;
    if a.swarms < 2 || a.index >= a.swarms || a.individuals == 0 {
        return Err(Failure::bad_input(
            "error: flags `--swarms`, `--index`, `--individuals`: need 2 ≤ swarms, index < swarms, individuals ≥ 1",
        ));
    }
    match a.kind.as_str() {
        "floor-event" => floor::peer(a, false),
        "floor-busy" => floor::peer(a, true),
        "lbcs" => payload::lbcs_peer(a),
        "uds" => payload::uds_peer(a),
        "futex" => futex::peer(a),
        "barrier" => barrier::peer(a),
        other => Err(Failure::bad_input(format!(
            "error: flag `--kind`: `{other}` is no bench peer\n  fix: floor-event, floor-busy, lbcs, uds, futex or barrier"
        ))),
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cpu: String,
    pub kernel: String,
    pub cores: usize,
    pub memory_gib: f64,
}

fn machine() -> Machine {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu = cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name").and_then(|r| r.split_once(':')))
        .map_or_else(|| "unknown".to_string(), |(_, v)| v.trim().to_string());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map_or_else(|_| "unknown".to_string(), |k| k.trim().to_string());
    let memory_gib = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemTotal:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / (1024.0 * 1024.0));
    Machine {
        cpu,
        kernel,
        cores: cores(),
        memory_gib,
    }
}

impl Transports {
    /// Runs the exchange of `swarms` peers of `n` individuals over lbcs, the socket baseline
    /// and the futex exchange, in domain `run_id`.
    fn measure(
        run_id: &str,
        swarms: usize,
        n: usize,
        rounds: usize,
        cpus: PeerCpus,
        scratch: &Path,
    ) -> Result<Self, Failure> {
        let over = |t| payload::measure(t, run_id, swarms, n, rounds, cpus, scratch);
        let (lbcs, lbcs_split) = over(Transport::Lbcs)?;
        let (uds, uds_split) = over(Transport::Uds)?;
        let (futex, futex_split) = over(Transport::Futex)?;
        Ok(Transports {
            lbcs,
            uds,
            futex,
            splits: Splits {
                lbcs: lbcs_split,
                uds: uds_split,
                futex: futex_split,
            },
        })
    }
}

/// The bare exchange of K processes in lockstep, as in the payload rows but at K = 2 and 4 at the
/// lockstep runs' size: no world, no monitor, no supervision. No lockstep round of K processes
/// on the same wake-ups can be shorter, so it bounds the lockstep targets from below.
#[derive(Debug, Clone, Serialize)]
pub struct BareExchange {
    pub swarms: usize,
    pub individuals_per_swarm: usize,
    pub rounds: usize,
    #[serde(flatten)]
    pub over: Transports,
}

#[derive(Debug, Clone, Serialize)]
pub struct Target {
    pub name: String,
    pub value: f64,
    /// `value` must be ≤ (`at_most`) or ≥ this.
    pub limit: f64,
    pub at_most: bool,
    pub met: bool,
    /// False when the measurement behind `value` came out beyond what the machine allows:
    /// then it is no result, and not met.
    pub measured: bool,
}

impl Target {
    fn new(name: &str, value: f64, limit: f64, at_most: bool) -> Self {
        Target {
            name: name.into(),
            value,
            limit,
            at_most,
            met: if at_most {
                value <= limit
            } else {
                value >= limit
            },
            measured: true,
        }
    }

    /// A target whose `value` rests on a measurement beyond its physical bound.
    fn no_result(self) -> Self {
        Target {
            met: false,
            measured: false,
            ..self
        }
    }
}

/// How much each part measures.
struct Plan {
    floor_trips: usize,
    lockstep_t_end: f64,
    payload_sizes: Vec<usize>,
    /// The small payloads measured again with both peers on one CPU.
    one_cpu_sizes: Vec<usize>,
    payload_rounds: fn(usize) -> usize,
    model: Vec<(usize, u64)>,
    paper_runs: usize,
    /// The K-scaling rows: the swarm counts, and the steps of their long runs times K (the
    /// more swarms, the slower a step and the fewer steps, at a similar wall time).
    kscale: (Vec<usize>, u64),
    /// The monitor's price: (N, steps) of each row.
    monitor: Vec<(usize, u64)>,
    /// Across the tunnel: floor trips and the null-controller run's end time.
    #[cfg_attr(not(feature = "tunnel"), allow(dead_code))]
    tunnel: (usize, f64),
}

impl Plan {
    fn new(quick: bool) -> Self {
        if quick {
            Plan {
                floor_trips: 2_000,
                lockstep_t_end: 25.0,
                payload_sizes: vec![8, 512, 65_536],
                one_cpu_sizes: vec![8],
                payload_rounds: |n| (4_000_000 / n).clamp(100, 2_000),
                // 8,192 only in the full bench: its O(N²) start-up checks alone take seconds in a
                // debug build, and CI runs this.
                model: vec![(16, 400), (256, 20), (2_048, 2), (4_096, 1)],
                paper_runs: 1,
                kscale: (vec![2, 4], 800),
                monitor: vec![(16, 400), (256, 40)],
                tunnel: (200, 5.0),
            }
        } else {
            Plan {
                floor_trips: 20_000,
                lockstep_t_end: 800.0,
                payload_sizes: vec![8, 64, 512, 4_096, 16_384, 65_536],
                one_cpu_sizes: vec![8, 64, 512],
                payload_rounds: |n| (100_000_000 / n).clamp(2_000, 20_000),
                model: vec![
                    (16, 16_000),
                    (256, 2_000),
                    (2_048, 100),
                    (4_096, 30),
                    (8_192, 8),
                ],
                paper_runs: 5,
                kscale: (vec![2, 4, 8, 16, 32, 64], 3_200),
                monitor: vec![(16, 4_000), (256, 400), (4_096, 40)],
                // About a millisecond a round: 8,000 rounds.
                tunnel: (2_000, 100.0),
            }
        }
    }
}

pub fn bench(opts: &BenchOptions) -> CommandResult {
    let base = match &opts.run_id {
        Some(id) => id.clone(),
        None => format!(
            "bench-{}-{:x}",
            lbcs::rundir::utc_timestamp(SystemTime::now(), false),
            std::process::id()
        ),
    };
    lbcs::cli::validate_run_id(&base)?;
    if base.len() > 80 {
        return Err(Failure::bad_input(
            "error: flag `--run-id`: at most 80 characters for a bench (its domains add a suffix)",
        ));
    }
    let out = &opts.out;
    std::fs::create_dir_all(out)
        .map_err(|e| lbcs::error::io_failure("create directory", out, e))?;
    let scratch = out.join(".scratch");
    std::fs::create_dir_all(&scratch)
        .map_err(|e| lbcs::error::io_failure("create directory", &scratch, e))?;
    let traces = opts.trace.then_some(out.as_path());
    let result = measure_all(opts.quick, &base, out, &scratch, traces);
    let _ = std::fs::remove_dir_all(&scratch);
    result
}

fn measure_all(
    quick: bool,
    base: &str,
    out: &Path,
    scratch: &Path,
    traces: Option<&Path>,
) -> CommandResult {
    let mut bench = Bench {
        plan: Plan::new(quick),
        base,
        scratch,
        traces,
        started: Instant::now(),
        domains: Vec::new(),
        leftovers: Vec::new(),
    };
    let results = bench.measure()?;
    let targets = targets(&results);
    let report = bench.report(quick, &results, &targets);
    lbcs::rundir::write_json(&out.join("bench.json"), &report)?;
    let mut md = markdown(&report, &results, &targets);
    md.push_str(&across_markdown(&report["across_hosts"], &results.lockstep));
    let md_path = out.join("bench.md");
    std::fs::write(&md_path, &md).map_err(|e| lbcs::error::io_failure("write", &md_path, e))?;
    plot::latency_png(&out.join("latency.png"), &results.points)?;
    lbcs::cli::print_stdout(&md);
    lbcs::cli::print_stdout(&format!("results: {}\n", out.display()));
    if !bench.leftovers.is_empty() {
        return Err(Failure::runtime(format!(
            "bench: shared memory was left behind: {}",
            bench.leftovers.join(", ")
        )));
    }
    Ok(exit::OK)
}

#[cfg(feature = "tunnel")]
type Across = tunnel::AcrossHosts;
#[cfg(not(feature = "tunnel"))]
type Across = serde_json::Value;

/// The three floors, and the one the others are held against.
struct Floors {
    /// The faster of the two event-driven placements: the stricter reference.
    event: Latency,
    free: Latency,
    pinned: Latency,
    busy: Latency,
}

/// Everything the bench measured.
struct Results {
    floors: Floors,
    lockstep: Vec<runs::Lockstep>,
    exchange: Vec<BareExchange>,
    points: Vec<PayloadPoint>,
    one_cpu: Vec<PayloadPoint>,
    model: Vec<runs::ModelSpeed>,
    paper: runs::EndToEnd,
    kscale: Vec<kscale::KRow>,
    monitor: Vec<monitor::MonitorCost>,
    across: Option<Across>,
}

impl Results {
    /// The median round of the pinned lockstep run with doorbells of `k` swarms.
    fn pinned(&self, k: usize) -> f64 {
        self.lockstep
            .iter()
            .find(|l| l.swarms == k && l.pinned && l.doorbells)
            .map_or(f64::NAN, |l| l.latency.median_us)
    }
}

/// The bench as it goes: every measurement in its own domain, checked afterwards for
/// shared memory left behind.
struct Bench<'a> {
    plan: Plan,
    base: &'a str,
    scratch: &'a Path,
    /// `--trace`: where the lockstep rows' timelines go.
    traces: Option<&'a Path>,
    started: Instant,
    domains: Vec<String>,
    leftovers: Vec<String>,
}

impl Bench<'_> {
    /// The run id of the measurement `name`.
    fn domain(&mut self, name: String) -> String {
        self.domains.push(name.clone());
        format!("{}-{name}", self.base)
    }

    fn check(&mut self, id: &str) {
        self.leftovers.extend(
            lbcs::transport::leftovers::leftovers(&lbcs::transport::prefix_for(id, None))
                .into_iter()
                .map(|p| p.display().to_string()),
        );
    }

    fn say(&self, what: &str) {
        tracing::info!(
            "bench: {what} ({:.1} s)",
            self.started.elapsed().as_secs_f64()
        );
    }

    fn measure(&mut self) -> Result<Results, Failure> {
        let floors = self.floors()?;
        let lockstep = self.lockstep()?;
        let exchange = self.exchanges()?;
        let points = self.payload_points(self.plan.payload_sizes.clone(), PeerCpus::OnePerPeer)?;
        let one_cpu = self.payload_points(self.plan.one_cpu_sizes.clone(), PeerCpus::Shared)?;
        let model = self.models()?;
        let paper = self.paper()?;
        let kscale = self.kscale()?;
        let monitor = self.monitor()?;
        let across = self.across()?;
        Ok(Results {
            kscale,
            monitor,
            floors,
            lockstep,
            exchange,
            points,
            one_cpu,
            model,
            paper,
            across,
        })
    }

    fn floor(&mut self, what: &str, name: &str, busy: bool, pin: bool) -> Result<Latency, Failure> {
        self.say(what);
        let id = self.domain(name.into());
        let latency = floor::measure(&id, busy, pin, self.plan.floor_trips)?;
        self.check(&id);
        Ok(latency)
    }

    fn floors(&mut self) -> Result<Floors, Failure> {
        let free = self.floor("floor, event-driven", "floor-event", false, false)?;
        let pinned = self.floor(
            "floor, event-driven, pinned",
            "floor-event-pinned",
            false,
            true,
        )?;
        let busy = self.floor("floor, busy-poll", "floor-busy", true, true)?;
        // The floor is the faster of the two event-driven placements: the stricter reference.
        let event = if pinned.median_us < free.median_us {
            pinned
        } else {
            free
        };
        Ok(Floors {
            event,
            free,
            pinned,
            busy,
        })
    }

    fn lockstep(&mut self) -> Result<Vec<runs::Lockstep>, Failure> {
        let mut lockstep = Vec::new();
        for k in [2, 4] {
            // Pinned also with iceoryx2's events instead of the doorbells: what they gain.
            for (pinned, doorbells) in [(false, true), (true, true), (true, false)] {
                let tag = match (pinned, doorbells) {
                    (false, _) => "",
                    (true, true) => "-pinned",
                    (true, false) => "-pinned-events",
                };
                self.say(&format!("lockstep K = {k}{tag}"));
                let row = format!("lockstep-k{k}{tag}");
                let id = self.domain(row.clone());
                let trace = self.traces.map(|d| d.join(format!("trace-{row}.json")));
                lockstep.push(runs::lockstep(
                    &id,
                    k,
                    pinned,
                    doorbells,
                    self.plan.lockstep_t_end,
                    self.scratch,
                    trace.as_deref(),
                )?);
                self.check(&id);
            }
        }
        Ok(lockstep)
    }

    fn exchanges(&mut self) -> Result<Vec<BareExchange>, Failure> {
        let mut exchange = Vec::new();
        for k in [2, 4] {
            self.say(&format!("bare exchange K = {k}"));
            let dir = self.scratch.join(format!("exchange-k{k}"));
            let n = runs::null_controller_individuals(&dir, k)?;
            let rounds = (self.plan.payload_rounds)(n);
            let id = self.domain(format!("exchange-k{k}"));
            let over = Transports::measure(&id, k, n, rounds, PeerCpus::OnePerPeer, self.scratch)?;
            self.check(&id);
            exchange.push(BareExchange {
                swarms: k,
                individuals_per_swarm: n,
                rounds,
                over,
            });
        }
        Ok(exchange)
    }

    fn payload_points(
        &mut self,
        sizes: Vec<usize>,
        cpus: PeerCpus,
    ) -> Result<Vec<PayloadPoint>, Failure> {
        sizes
            .into_iter()
            .map(|n| self.payload_point(n, cpus))
            .collect()
    }

    fn payload_point(&mut self, n: usize, cpus: PeerCpus) -> Result<PayloadPoint, Failure> {
        let tag = match cpus {
            PeerCpus::OnePerPeer => "",
            PeerCpus::Shared => "-one-cpu",
            PeerCpus::Scheduler => "-unpinned",
        };
        self.say(&format!("payload {n} per swarm{tag}"));
        let rounds = (self.plan.payload_rounds)(n);
        let id = self.domain(format!("payload-{n}{tag}"));
        let over = Transports::measure(&id, 2, n, rounds, cpus, self.scratch)?;
        self.check(&id);
        Ok(PayloadPoint {
            individuals_per_swarm: n,
            bytes_per_state: n * std::mem::size_of::<lbcs::protocol::Individual>()
                + std::mem::size_of::<lbcs::protocol::StateHeader>(),
            rounds,
            speedup: over.uds.median_us / over.lbcs.median_us,
            speedup_mean: over.uds.mean_us / over.lbcs.mean_us,
            over,
        })
    }

    fn models(&mut self) -> Result<Vec<runs::ModelSpeed>, Failure> {
        let mut model = Vec::new();
        for (n, steps) in self.plan.model.clone() {
            self.say(&format!("model N = {n}"));
            let id = self.domain(format!("model-{n}"));
            model.push(runs::model_speed(&id, n, steps, self.scratch)?);
            self.check(&id);
        }
        Ok(model)
    }

    fn paper(&mut self) -> Result<runs::EndToEnd, Failure> {
        self.say("paper scenario end to end");
        let ids: Vec<String> = (0..self.plan.paper_runs)
            .map(|i| self.domain(format!("paper-{i}")))
            .collect();
        let paper = runs::paper_end_to_end(&ids, self.scratch)?;
        for id in &ids {
            self.check(id);
        }
        Ok(paper)
    }

    fn kscale(&mut self) -> Result<Vec<kscale::KRow>, Failure> {
        let (counts, swarm_steps) = self.plan.kscale.clone();
        let mut rows = Vec::new();
        for k in counts {
            let steps = (swarm_steps / k as u64).max(25);
            self.say(&format!("K = {k} swarms of {}", kscale::INDIVIDUALS));
            let id = self.domain(format!("kscale-{k}"));
            rows.push(kscale::measure(&id, k, steps, self.scratch)?);
            for part in ["one", "long-1", "long-2", "floor-1", "floor-2"] {
                self.check(&format!("{id}-{part}"));
            }
        }
        Ok(rows)
    }

    fn monitor(&mut self) -> Result<Vec<monitor::MonitorCost>, Failure> {
        let mut rows = Vec::new();
        for (n, steps) in self.plan.monitor.clone() {
            self.say(&format!("the monitor's checks at N = {n}"));
            let id = self.domain(format!("monitor-{n}"));
            rows.push(monitor::measure(&id, n, steps, self.scratch)?);
            self.check(&id);
        }
        Ok(rows)
    }

    /// Last: from here on this process opens services for a run spread over hosts.
    #[cfg(feature = "tunnel")]
    fn across(&mut self) -> Result<Option<Across>, Failure> {
        self.say("across two domains through the Zenoh tunnel");
        let floor_id = self.domain("tunnel-floor".into());
        let round_id = self.domain("tunnel-round".into());
        let (trips, t_end) = self.plan.tunnel;
        let across = tunnel::measure(&floor_id, &round_id, trips, t_end, self.scratch)?;
        self.check(&floor_id);
        self.check(&round_id);
        Ok(Some(across))
    }

    #[cfg(not(feature = "tunnel"))]
    fn across(&mut self) -> Result<Option<Across>, Failure> {
        Ok(None)
    }

    /// `bench.json`.
    fn report(&self, quick: bool, r: &Results, targets: &[Target]) -> serde_json::Value {
        json!({
            "lbcs_version": env!("CARGO_PKG_VERSION"),
            "iceoryx2": "0.10.0",
            "quick": quick,
            "run_id": self.base,
            "machine": machine(),
            "unix_time": SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
            "bench_wall_s": self.started.elapsed().as_secs_f64(),
            "floor": {
                "event": r.floors.event,
                "event_unpinned": r.floors.free,
                "event_pinned": r.floors.pinned,
                "busy": r.floors.busy,
                "trips": self.plan.floor_trips,
            },
            "lockstep": r.lockstep,
            "bare_exchange": r.exchange,
            "payload": r.points,
            "payload_one_cpu": r.one_cpu,
            "model": r.model,
            "paper_end_to_end": r.paper,
            "k_scaling": r.kscale,
            "monitor_checks": r.monitor,
            "across_hosts": r.across,
            "targets": targets,
            "domains": self.domains,
            "leftovers": self.leftovers,
        })
    }
}

fn targets(r: &Results) -> Vec<Target> {
    let floor = r.floors.event.median_us;
    let at = |n: usize| r.points.iter().find(|p| p.individuals_per_swarm == n);
    let mut targets = vec![
        Target::new(
            "lockstep K=2 (run --pin) median / floor event-driven one-way median",
            r.pinned(2) / floor,
            1.5,
            true,
        ),
        Target::new(
            "lockstep K=4 (run --pin) median / floor event-driven one-way median",
            r.pinned(4) / floor,
            3.0,
            true,
        ),
    ];
    if let Some(p) = at(65_536) {
        targets.push(Target::new(
            "payload 65,536/swarm: baseline / lbcs (medians)",
            p.speedup,
            3.0,
            false,
        ));
    }
    if let Some(p) = at(8) {
        targets.push(Target::new(
            "payload 8/swarm: baseline / lbcs (medians)",
            p.speedup,
            1.5,
            false,
        ));
    }
    if let Some(m) = r.model.iter().find(|m| m.individuals == 4_096) {
        targets.push(Target::new(
            "model N=2x2,048: run --pin / reference steps/s",
            m.ratio_pinned,
            1.8,
            false,
        ));
        if let Some(of_ceiling) = m.ratio_of_ceiling {
            let target = Target::new(
                "model N=2x2,048: run / reference against two references at once / one alone",
                of_ceiling,
                0.9,
                false,
            );
            targets.push(match m.ceiling_implausible {
                true => target.no_result(),
                false => target,
            });
        }
    }
    targets.push(Target::new(
        "paper scenario end to end, wall s (median)",
        r.paper.median_s,
        2.0,
        true,
    ));
    targets.push(Target::new(
        "paper scenario end to end: run --trace / run (medians)",
        r.paper.traced_median_s / r.paper.median_s,
        1.1,
        true,
    ));
    targets.push(Target::new(
        "paper scenario end to end: run / run with a trusting monitor (medians)",
        r.paper.median_s / r.paper.trusting_median_s,
        1.1,
        true,
    ));
    targets.extend(kscale_targets(&r.kscale));
    targets
}

/// The K-scaling rows' targets, for the rows this bench has.
fn kscale_targets(rows: &[kscale::KRow]) -> Vec<Target> {
    let row = |k: usize| rows.iter().find(|r| r.swarms == k);
    let mut targets = Vec::new();
    if let Some(r) = row(16) {
        targets.push(Target::new(
            "K=16 x 8: run / reference rounds/s after start-up",
            r.ratio,
            0.7,
            false,
        ));
    }
    if let Some(r) = row(32) {
        targets.push(Target::new(
            "K=32 x 8: run / reference rounds/s after start-up",
            r.ratio,
            0.5,
            false,
        ));
        targets.push(Target::new(
            "K=32 x 8: run round / futex barrier round",
            r.run_round_us / r.floor_round_us,
            2.0,
            true,
        ));
        targets.push(Target::new("K=32 x 8: start-up s", r.startup_s, 1.0, true));
    }
    if let Some(r) = row(64) {
        targets.push(Target::new("K=64 x 8: start-up s", r.startup_s, 2.0, true));
        targets.push(Target::new(
            "K=64 x 8: run bit-identical to reference (1 = yes)",
            f64::from(u8::from(r.identical)),
            1.0,
            false,
        ));
    }
    targets
}

/// The section on a run across hosts, from `bench.json`'s `across_hosts`.
fn across_markdown(across: &serde_json::Value, lockstep: &[runs::Lockstep]) -> String {
    let mut s = String::from("\n### Across hosts: two domains joined by the Zenoh tunnel (µs)\n\n");
    let lat = |v: &serde_json::Value| -> Option<Latency> { serde_json::from_value(v.clone()).ok() };
    let (Some(floor), Some(round)) = (lat(&across["floor"]), lat(&across["round"]["latency"]))
    else {
        s.push_str(
            "Not measured: this lbcs-world was built without the `tunnel` feature (`cargo build --release --features lbcs-world/tunnel`).\n",
        );
        return s;
    };
    s.push_str(&format!(
        "{}. The last column is the median against the tunnel's floor. With window 16 an agent runs ahead in bursts and then waits for the other host, so a round's median says little about the rate: the mean is its reciprocal.\n\n| measurement | median | mean | p99 | p99.9 | max | / tunnel floor |\n|---|---:|---:|---:|---:|---:|---:|\n",
        across["transport"].as_str().unwrap_or("?")
    ));
    let f = floor.median_us;
    let row = |name: &str, l: &Latency| {
        format!(
            "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}× |\n",
            l.median_us,
            l.mean_us,
            l.p99_us,
            l.p999_us,
            l.max_us,
            l.median_us / f
        )
    };
    s.push_str(&row(
        "floor: one-way through the tunnel, event-driven",
        &floor,
    ));
    s.push_str(&row(
        "lbcs lockstep round, K = 2, null controller, agent `blue` in the other domain",
        &round,
    ));
    if let Some(one_host) = lockstep
        .iter()
        .find(|l| l.swarms == 2 && !l.pinned && l.doorbells)
    {
        s.push_str(&row(
            "lbcs lockstep round, K = 2, null controller, one host (as above)",
            &one_host.latency,
        ));
    }
    s
}

/// The exchanges where a round is a wake-up: the payloads up to 512 individuals per swarm
/// and the bare exchanges, each named up to its individuals per swarm ("payload, K = 2, 8"):
/// each table says the unit its own way.
fn small_exchanges<'a>(
    exchange: &'a [BareExchange],
    points: &'a [PayloadPoint],
) -> Vec<(String, &'a Transports)> {
    let payloads = points
        .iter()
        .filter(|p| p.individuals_per_swarm <= 512)
        .map(|p| {
            let name = format!("payload, K = 2, {}", p.individuals_per_swarm);
            (name, &p.over)
        });
    let bare = exchange.iter().map(|e| {
        let name = format!(
            "bare exchange, K = {}, {}",
            e.swarms, e.individuals_per_swarm
        );
        (name, &e.over)
    });
    payloads.chain(bare).collect()
}

/// Where the round is a wake-up: lbcs and the baseline against the futex exchange, the least
/// any transport that sleeps can do, by medians and by means.
fn wake_bound_markdown(exchanges: &[(String, &Transports)]) -> String {
    let mut s = String::from(
        "\n### Where the round is a wake-up: against the cheapest event-driven exchange (µs)\n\n\
         The futex exchange runs the same protocol over one shared mapping with a futex word per \
         peer: no syscall unless a peer has to sleep, and a `FUTEX_WAKE` only for the first \
         publication after someone went to sleep. No transport that sleeps rather than spins can \
         do a round with fewer kernel crossings. Its laps, like everyone's here, mix rounds \
         without a sleep and rounds with one, so medians depend on how the rounds split; the \
         means are the rates.\n\n",
    );
    s.push_str(&against_bound_header("exchange"));
    for (name, t) in exchanges {
        s.push_str(&against_bound_row(&format!("{name} individuals/swarm"), t));
    }
    s
}

/// The header of a table of [`against_bound_row`]s, whose first column is `first_column`.
fn against_bound_header(first_column: &str) -> String {
    format!(
        "| {first_column} | lbcs median | lbcs mean | baseline median | baseline mean | futex median | futex mean | baseline / lbcs (medians) | baseline / lbcs (means) | baseline / futex (medians) | baseline / futex (means) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
}

/// A row of lbcs, the baseline and the futex exchange, by medians and by means.
fn against_bound_row(name: &str, t: &Transports) -> String {
    let (lbcs, uds, futex) = (&t.lbcs, &t.uds, &t.futex);
    format!(
        "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}× | {:.2}× | {:.2}× | {:.2}× |\n",
        lbcs.median_us,
        lbcs.mean_us,
        uds.median_us,
        uds.mean_us,
        futex.median_us,
        futex.mean_us,
        uds.median_us / lbcs.median_us,
        uds.mean_us / lbcs.mean_us,
        uds.median_us / futex.median_us,
        uds.mean_us / futex.mean_us,
    )
}

/// The small payloads again with both peers on one CPU: no CPU is woken, so what a round
/// costs is the transports' own work and two switches between the peers.
fn one_cpu_markdown(points: &[PayloadPoint]) -> String {
    if points.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "\n### Both peers on one CPU: the transports without the wake-up of another CPU (µs)\n\n\
         The same exchanges with both peers pinned to the first CPU, as the default placement \
         packs a small run's agents. A peer that waits gives the CPU to the one whose state it \
         waits for, so no halted CPU is woken: what is left of a round is the transports' own \
         work and the switches between the two peers. Half the rounds still sleep, but a sleep \
         now costs a switch, so medians and means agree.\n\n",
    );
    s.push_str(&against_bound_header("individuals/swarm"));
    for p in points {
        s.push_str(&against_bound_row(
            &p.individuals_per_swarm.to_string(),
            &p.over,
        ));
    }
    s
}

/// How the rounds split between those that slept and those that found the state there.
fn split_markdown(exchanges: &[(String, &Transports)]) -> String {
    let mut s = String::from(
        "\n### How the rounds split: rounds that slept, rounds that found the state there\n\n\
         Each peer notes for every round whether it went to sleep in the kernel (a futex or \
         WaitSet wait, a `poll`) before the peer's state came. Where the rounds alternate, about \
         half are of each kind, and a median falls in the upper tail of the kind with a few \
         more rounds; two successive laps hold one wake-up each, and their median does not \
         depend on the split.\n\n\
         | exchange | transport | rounds that slept | successive rounds alternating | median lap | median lap, slept | median lap, no sleep | median of two successive laps |\n\
         |---|---|---:|---:|---:|---:|---:|---:|\n",
    );
    for (name, t) in exchanges {
        let named = [
            ("lbcs", &t.lbcs, &t.splits.lbcs),
            ("baseline", &t.uds, &t.splits.uds),
            ("futex", &t.futex, &t.splits.futex),
        ];
        for (transport, latency, split) in named {
            s.push_str(&format!(
                "| {name}/swarm | {transport} | {:.1} % | {:.1} % | {:.2} | {} | {} | {:.2} |\n",
                100.0 * split.slept_share,
                100.0 * split.alternation,
                latency.median_us,
                optional_us(split.slept_median_us, ""),
                optional_us(split.awake_median_us, ""),
                split.pair_median_us,
            ));
        }
    }
    s
}

/// A median in µs followed by `unit`, or a dash where there was nothing to take it of.
fn optional_us(v: Option<f64>, unit: &str) -> String {
    v.map_or_else(|| "—".to_string(), |v| format!("{v:.2}{unit}"))
}

/// Where the pinned model runs' rounds went: each agent's own work and its waits, against
/// the reference's time for one swarm's share of a round.
fn agent_rounds_markdown(model: &[runs::ModelSpeed]) -> String {
    let mut s = String::from(
        "\n### Full model, `run --pin`: each agent's rounds, work and waits (µs, means)\n\n\
         Both swarms have N/2 individuals, so both agents' work is the same number of pairs; \
         *work* is a round less its waits for the horizon and the other agent's state. A lockstep \
         round lasts as long as the slower agent's, so `run --pin` / reference = 2 × the \
         reference's share of a round / the longer of the two mean rounds.\n\n\
         | N (total) | reference, per round and swarm | agent 0: round | work | wait | agent 1: round | work | wait | most work / reference's share |\n\
         |---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for m in model {
        let Some(busiest) = busiest_agent(m) else {
            continue;
        };
        let us = |ms: f64| format!("{:.1}", 1e3 * ms);
        s.push_str(&format!(
            "| {} | {} |",
            m.individuals,
            us(m.reference_round_ms_per_swarm)
        ));
        for a in &m.run_pinned_agents {
            s.push_str(&format!(
                " {} | {} | {} |",
                us(a.round_ms),
                us(a.work_ms),
                us(a.wait_ms)
            ));
        }
        s.push_str(&format!(
            " {:.2}× |\n",
            busiest.work_ms / m.reference_round_ms_per_swarm
        ));
    }
    s
}

/// The agent that worked longest per round in the counted `run --pin`: the one on the slower
/// CPU, the pairs being the same.
fn busiest_agent(m: &runs::ModelSpeed) -> Option<&runs::AgentRounds> {
    m.run_pinned_agents
        .iter()
        .max_by(|a, b| a.work_ms.total_cmp(&b.work_ms))
}

/// What the model target's ratio is made of in this run.
fn model_note(m: &runs::ModelSpeed) -> String {
    let Some(busiest) = busiest_agent(m) else {
        return String::new();
    };
    let longest_round = m
        .run_pinned_agents
        .iter()
        .map(|a| a.round_ms)
        .fold(0.0, f64::max);
    let laziest = m
        .run_pinned_agents
        .iter()
        .map(|a| a.work_ms)
        .fold(f64::INFINITY, f64::min);
    let each = |f: fn(&runs::AgentRounds) -> f64| {
        let v: Vec<String> = m
            .run_pinned_agents
            .iter()
            .map(|a| format!("{:.3}", f(a)))
            .collect();
        v.join(" and ")
    };
    let ceiling = match (m.two_process_ceiling, m.ratio_of_ceiling) {
        (Some(c), Some(_)) if m.ceiling_implausible => format!(
            " This machine's two-process ceiling (two `reference`s of one swarm of 2,048 at once, \
             against one alone) read {c:.2}× in the last of its tries, each beyond its bounds \
             (more than two processes get from this machine's CPUs, or less than `run` \
             reached): a neighbour slowed some of its references, and `run`'s {:.2}× of \
             `reference` has no ceiling to be measured against in this bench.",
            m.ratio
        ),
        (Some(c), Some(of)) => format!(
            " This machine's two-process ceiling (two `reference`s of one swarm of 2,048 at once, \
             against one alone): {c:.2}×; `run` with default flags reaches {:.2}× of \
             `reference`, {:.0} % of it.",
            m.ratio,
            100.0 * of
        ),
        _ => String::new(),
    };
    format!(
        "\nModel N = 2 × 2,048 (`run --pin`): {:.2}× = 2 × {:.3} ms (the reference's share of a \
         round) / {:.3} ms (the longer of the agents' mean rounds). The agents worked {} ms a \
         round and waited {} ms: the same number of pairs took {:.1} % longer on one agent's CPU \
         than on the other's, and the agent with the most work waited {:.1} % of its rounds.{ceiling}\n",
        m.ratio_pinned,
        m.reference_round_ms_per_swarm,
        longest_round,
        each(|a| a.work_ms),
        each(|a| a.wait_ms),
        100.0 * (busiest.work_ms / laziest - 1.0),
        100.0 * busiest.wait_ms / busiest.round_ms,
    )
}

/// What decides the 8-individual target's medians in this run.
fn small_payload_note(p: &PayloadPoint) -> String {
    let medians = |name: &str, latency: &Latency, split: &LapSplit| {
        format!(
            "{name}'s median, {:.2} µs, against {} for its rounds without a sleep and {} for \
             those that slept ({:.1} % of its rounds, alternating in {:.1} % of successive ones)",
            latency.median_us,
            optional_us(split.awake_median_us, " µs"),
            optional_us(split.slept_median_us, " µs"),
            100.0 * split.slept_share,
            100.0 * split.alternation,
        )
    };
    let (l, u, f) = (
        &p.over.splits.lbcs,
        &p.over.splits.uds,
        &p.over.splits.futex,
    );
    format!(
        "\nPayload {}/swarm by medians: {}; {}. By the median of two successive laps (one \
         wake-up each): baseline / lbcs {:.2}×, baseline / futex exchange {:.2}×.\n",
        p.individuals_per_swarm,
        medians("lbcs", &p.over.lbcs, l),
        medians("the baseline", &p.over.uds, u),
        u.pair_median_us / l.pair_median_us,
        u.pair_median_us / f.pair_median_us,
    )
}

fn lat_row(name: &str, l: &Latency, floor: f64) -> String {
    format!(
        "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}× |\n",
        l.median_us,
        l.p99_us,
        l.p999_us,
        l.max_us,
        l.median_us / floor
    )
}

fn markdown(report: &serde_json::Value, r: &Results, targets: &[Target]) -> String {
    let m = &report["machine"];
    let mut s = format!(
        "## lbcs-world bench{}\n\nMachine: {}, {} cores, {:.0} GiB, Linux {}; lbcs {}, iceoryx2 0.10.0.\n\n",
        if report["quick"].as_bool() == Some(true) {
            " --quick"
        } else {
            ""
        },
        m["cpu"].as_str().unwrap_or("?"),
        m["cores"],
        m["memory_gib"].as_f64().unwrap_or(0.0),
        m["kernel"].as_str().unwrap_or("?"),
        env!("CARGO_PKG_VERSION"),
    );
    s.push_str(&latency_markdown(r));
    s.push_str(&payload_markdown(&r.points));
    let small = small_exchanges(&r.exchange, &r.points);
    s.push_str(&wake_bound_markdown(&small));
    s.push_str(&split_markdown(&small));
    s.push_str(&one_cpu_markdown(&r.one_cpu));
    s.push_str(&model_markdown(&r.model));
    s.push_str(&agent_rounds_markdown(&r.model));
    let paper = &r.paper;
    s.push_str(&format!(
        "\nPaper scenario end to end (`lbcs-world run`, spawn to exit): median {:.3} s over {} run(s), \
         with the default placement (the two agents packed onto one CPU); {:.3} s with \
         `--placement scheduler` ({:.2}× as long); {:.3} s with `--trace` ({:.2}× as long).\n",
        paper.median_s,
        paper.runs_s.len(),
        paper.scheduler_median_s,
        paper.scheduler_median_s / paper.median_s,
        paper.traced_median_s,
        paper.traced_median_s / paper.median_s
    ));
    s.push_str(&kscale_markdown(&r.kscale));
    s.push_str(&monitor::markdown(
        &r.monitor,
        paper.median_s,
        paper.trusting_median_s,
    ));
    s.push_str(&targets_markdown(targets));
    s.push_str(&notes_markdown(r));
    s
}

/// The K-scaling table.
fn kscale_markdown(rows: &[kscale::KRow]) -> String {
    let mut s = format!(
        "\n### Many swarms: K swarms of {} individuals, rk4 (rounds/s after start-up)\n\n\
         *barrier / reference* is the futex barrier's rounds/s (K processes) over `reference`'s: what run / reference would be if a round cost only the barrier of one process per swarm, with no model work and no exchange. Past 4 swarms `run` gives each agent process several swarms (*processes*), which sleeps once a round for all of them; *its barrier* is the barrier of that many processes, the floor of such a run (none for a single process).\n\n\
         | K | placement | processes | start-up (s) | `run` rounds/s | `reference` rounds/s | run / reference | barrier / reference | wake-ups per process and round | `run` round (µs) | futex barrier round (µs) | round / barrier | its barrier round (µs) | round / its barrier | bit-identical | violations |\n\
         |---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|\n",
        kscale::INDIVIDUALS
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {:.2} | {:.0} | {:.0} | {:.2} | {:.2} | {:.2} | {:.0} | {:.1} | {:.1} | {} | {} | {} | {} |\n",
            r.swarms,
            r.placement,
            r.agent_processes,
            r.startup_s,
            r.run_rounds_per_s,
            r.reference_rounds_per_s,
            r.ratio,
            r.barrier_bound,
            r.wake_ups_per_round,
            r.run_round_us,
            r.floor_round_us,
            r.run_round_us / r.floor_round_us,
            r.processes_floor_round_us
                .map_or("—".to_string(), |f| format!("{f:.1}")),
            r.processes_floor_round_us
                .map_or("—".to_string(), |f| format!("{:.1}", r.run_round_us / f)),
            if r.identical { "yes" } else { "**no**" },
            r.violations
        ));
    }
    s
}

/// The latency table: the floors, the lockstep rounds and the bare exchanges.
fn latency_markdown(r: &Results) -> String {
    let floor = r.floors.event.median_us;
    let mut s = format!(
        "### Latency (µs; the last column is the median against the floor, the faster event-driven one: {floor:.2} µs)\n\n"
    );
    s.push_str(
        "| measurement | median | p99 | p99.9 | max | / floor |\n|---|---:|---:|---:|---:|---:|\n",
    );
    let floors = [
        (
            "floor: iceoryx2 one-way, event-driven, unpinned",
            &r.floors.free,
        ),
        (
            "floor: iceoryx2 one-way, event-driven, pinned to CPUs 0 and 1",
            &r.floors.pinned,
        ),
        ("floor: iceoryx2 one-way, busy-poll, pinned", &r.floors.busy),
    ];
    for (name, l) in floors {
        s.push_str(&lat_row(name, l, floor));
    }
    for l in &r.lockstep {
        let placement = match (l.pinned, l.doorbells) {
            (false, true) => "unpinned",
            (true, true) => "`run --pin`",
            (true, false) => "`run --pin --no-doorbells` (woken by iceoryx2 events)",
            (false, false) => "unpinned, `--no-doorbells`",
        };
        s.push_str(&lat_row(
            &format!(
                "lbcs lockstep round, K = {}, null controller, window {}, {placement}",
                l.swarms, l.window
            ),
            &l.latency,
            floor,
        ));
    }
    for e in &r.exchange {
        for (transport, l) in [
            ("lbcs::ipc", &e.over.lbcs),
            ("copy baseline over Unix sockets", &e.over.uds),
        ] {
            s.push_str(&lat_row(
                &format!(
                    "bare exchange, K = {}, {} individuals/swarm, {transport}, pinned (no world, no monitor)",
                    e.swarms, e.individuals_per_swarm
                ),
                l,
                floor,
            ));
        }
    }
    s
}

fn payload_markdown(points: &[PayloadPoint]) -> String {
    let mut s = String::from("\n### Round latency against payload, K = 2 (µs)\n\n");
    s.push_str("| individuals/swarm | bytes/state | lbcs median | lbcs p99 | lbcs p99.9 | lbcs max | baseline median | baseline p99 | baseline p99.9 | baseline max | baseline / lbcs |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for p in points {
        s.push_str(&format!(
            "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}× |\n",
            p.individuals_per_swarm,
            p.bytes_per_state,
            p.over.lbcs.median_us,
            p.over.lbcs.p99_us,
            p.over.lbcs.p999_us,
            p.over.lbcs.max_us,
            p.over.uds.median_us,
            p.over.uds.p99_us,
            p.over.uds.p999_us,
            p.over.uds.max_us,
            p.speedup
        ));
    }
    s
}

fn model_markdown(model: &[runs::ModelSpeed]) -> String {
    let runs_s = |v: &[f64]| {
        v.iter()
            .map(|r| format!("{r:.1}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut s = String::from(
        "\n### Full model, rk4: steps per second\n\n| N (total) | steps | reference steps/s (before, after) | run steps/s (both; placement) | run / reference | `run --pin` steps/s (both) | `run --pin` / reference | run wall s | reference wall s | CPUs used: run | CPUs used: reference | bit-identical |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for m in model {
        s.push_str(&format!(
            "| {} | {} | {:.1} ({}) | {:.1} ({}; {}) | {:.2}× | {:.1} ({}) | {:.2}× | {:.2} | {:.2} | {:.2} | {:.2} | {} |\n",
            m.individuals,
            m.steps,
            m.reference_steps_per_s,
            runs_s(&m.reference_runs_steps_per_s),
            m.run_steps_per_s,
            runs_s(&m.run_runs_steps_per_s),
            m.run_placement,
            m.ratio,
            m.run_pinned_steps_per_s,
            runs_s(&m.run_pinned_runs_steps_per_s),
            m.ratio_pinned,
            m.run_wall_s,
            m.reference_wall_s,
            m.run_cores,
            m.reference_cores,
            if m.identical { "yes" } else { "NO" }
        ));
    }
    s.push_str(
        "\n`run` is `lbcs-world run` as a user starts it: its default placement packs the agents \
         onto one CPU when their rounds are small and leaves them to the scheduler otherwise. The \
         reference runs once before and once after the runs, `run --pin` once before and once \
         after the two runs of `run`; for each the faster of the two is the one the ratios use.\n",
    );
    s
}

fn targets_markdown(targets: &[Target]) -> String {
    let mut s =
        String::from("\n### Targets\n\n| target | value | limit | met |\n|---|---:|---:|---|\n");
    for t in targets {
        s.push_str(&format!(
            "| {} | {:.3} | {} {} | {} |\n",
            t.name,
            t.value,
            if t.at_most { "≤" } else { "≥" },
            t.limit,
            match (t.measured, t.met) {
                (false, _) => "no result",
                (true, true) => "yes",
                (true, false) => "**no**",
            }
        ));
    }
    s
}

/// The notes under the targets: what the small payload, the model, the bounds from below
/// and the doorbells say.
fn notes_markdown(r: &Results) -> String {
    let mut s = String::new();
    if let Some(p) = r.points.iter().find(|p| p.individuals_per_swarm == 8) {
        s.push_str(&small_payload_note(p));
    }
    if let Some(m) = r.model.iter().find(|m| m.individuals == 4_096) {
        s.push_str(&model_note(m));
    }
    s.push_str(&bounds_note(&r.exchange, r.floors.event.median_us));
    s.push_str(&doorbells_note(&r.lockstep));
    if let Some(p) = r.points.iter().find(|p| p.individuals_per_swarm == 8) {
        s.push_str(&format!(
            "\nPayload 8/swarm against the cheapest event-driven exchange: the baseline over the futex exchange is {:.2}× by medians and {:.2}× by means (lbcs: {:.2}× and {:.2}×).\n",
            p.over.uds.median_us / p.over.futex.median_us,
            p.over.uds.mean_us / p.over.futex.mean_us,
            p.speedup,
            p.speedup_mean,
        ));
    }
    if let Some(p) = r.one_cpu.iter().find(|p| p.individuals_per_swarm == 8) {
        s.push_str(&format!(
            "\nPayload 8/swarm with both peers on one CPU (no CPU woken): baseline / lbcs {:.2}× by medians and {:.2}× by means; baseline / futex exchange {:.2}× and {:.2}×.\n",
            p.speedup,
            p.speedup_mean,
            p.over.uds.median_us / p.over.futex.median_us,
            p.over.uds.mean_us / p.over.futex.mean_us,
        ));
    }
    s
}

fn bounds_note(exchange: &[BareExchange], floor: f64) -> String {
    let mut s = String::new();
    if !exchange.is_empty() {
        s.push_str("\nBounds from below: a lockstep round of K agents does all that their bare exchange does (publish, wake the peers, wait for every peer's state, copy it out) on the same wake-ups, and the world's and the monitor's share on top. Bare exchange over lbcs::ipc against the floor in this run:");
        for e in exchange {
            s.push_str(&format!(
                " K = {}: {:.2}×;",
                e.swarms,
                e.over.lbcs.median_us / floor
            ));
        }
        s.pop();
        s.push_str(".\n");
    }
    s
}

fn doorbells_note(lockstep: &[runs::Lockstep]) -> String {
    let pinned_with = |k: usize, doorbells: bool| {
        lockstep
            .iter()
            .find(|l| l.swarms == k && l.pinned && l.doorbells == doorbells)
            .map(|l| l.latency.median_us)
    };
    let gains: Vec<String> = [2, 4]
        .into_iter()
        .filter_map(|k| {
            let (with, without) = (pinned_with(k, true)?, pinned_with(k, false)?);
            Some(format!(
                "K = {k}: {with:.2} against {without:.2} µs ({:.2}× faster)",
                without / with
            ))
        })
        .collect();
    match gains.is_empty() {
        true => String::new(),
        false => format!(
            "\nDoorbells against iceoryx2's events (`run --pin` with and without `--no-doorbells`, medians): {}.\n",
            gains.join("; ")
        ),
    }
}
