//! `lbcs-world sweep`: a campaign of runs over the Cartesian product of scenario values
//! (`--set KEY=V1,V2,…`) times seeds, each a normal `lbcs-world run` in a run directory of its
//! own, up to J at once on disjoint CPUs; the table `sweep.csv`, the plot `sweep.png`, faulted
//! twins (`--chaos`), shards (`--shard`, `sweep merge`) and `--resume`. Its rooms:
//! - `keys`: key paths and values over the scenario's TOML document;
//! - `plan`: the product × seeds, validated, with labels, shards and the sweep's identity;
//! - `manifest`: `sweep.json`, what the sweep is;
//! - `record`: what a run leaves that the sweep reads, and what counts as finished;
//! - `executor`, `cpus`, `signals`, `progress`: running the runs, their CPUs, Ctrl-C, the bar;
//! - `table`: `sweep.csv`; `merge`: shards into one table; `plot`: `sweep.png`.

mod cpus;
mod executor;
mod keys;
mod manifest;
mod merge;
mod plan;
mod plot;
mod progress;
mod record;
mod signals;
mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use lbcs::error::{CommandResult, Failure, exit, io_failure};

use executor::{End, Executor, Job};
use manifest::Manifest;
use plan::{Plan, Point, Request, Shard};
use progress::Progress;
use record::Record;
use table::{SWEEP_CSV, Table};

/// `lbcs-world sweep`, or `lbcs-world sweep merge`.
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepCommand {
    #[command(subcommand)]
    merge: Option<SweepSub>,
    #[command(flatten)]
    args: SweepArgs,
}

#[derive(Subcommand, Debug)]
enum SweepSub {
    /// Merge the directories of a sweep's shards into one `sweep.csv` and `sweep.png`;
    /// refuses directories of different sweeps.
    Merge {
        /// The shards' sweep directories (their `--out`).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Directory for the merged table and plot.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Args, Debug)]
struct SweepArgs {
    /// Base scenario file (default: the embedded paper scenario).
    scenario: Option<PathBuf>,
    /// A key and its values, e.g. `swarm.*.gains.alpha=25,50` (repeatable; the runs are the
    /// product of all): `seed`, `time.dt`, `swarm.NAME.…`, `swarm.*.…`, `obstacle.N.…`, any
    /// value of the scenario. One value sets a key for every run.
    #[arg(long = "set", value_name = "KEY=V1,V2,…")]
    sets: Vec<String>,
    /// Seeds to run each point with: `A..B` (A to B−1), `A..=B` (A to B) or `A`.
    #[arg(long, value_name = "A..B")]
    seeds: Option<String>,
    /// Run every point twice: fault-free, and with N random faults drawn from its seed
    /// (`run --chaos N`); the row says whether the faulted twin's logs are identical.
    #[arg(long, value_name = "N")]
    chaos: Option<u32>,
    /// Runs at a time (default: one per CPU this process may use); concurrent runs get
    /// disjoint CPUs while there are enough.
    #[arg(long, value_name = "J")]
    jobs: Option<usize>,
    /// Run only shard I of N (I counted from 1: Slurm's `--array=1-N`): every N-th point
    /// from the I-th; merge the shards with `sweep merge`.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Continue the sweep in --out: skip every run whose directory holds a finished run of
    /// the same resolved scenario, run the rest.
    #[arg(long)]
    resume: bool,
    /// The sweep's directory: `sweep.json`, `sweep.csv`, `sweep.png` and `runs/`.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// Base of the runs' ids (run N is `<ID>-N`, its faulted twin `<ID>-N-chaos`); default
    /// `sweep-<identity>-<pid>`.
    #[arg(long)]
    run_id: Option<String>,
}

pub fn command(cmd: SweepCommand) -> CommandResult {
    match cmd.merge {
        Some(SweepSub::Merge { dirs, out }) => merge::merge(&dirs, &out),
        None => sweep(&cmd.args),
    }
}

fn bad_flag(flag: &str, what: String, fix: &str) -> Failure {
    Failure::bad_input(format!("error: flag `{flag}`: {what}\n  fix: {fix}"))
}

/// The sweep: every check first (exit 2), then the runs.
fn sweep(a: &SweepArgs) -> CommandResult {
    let out = a.out.clone().ok_or_else(|| {
        bad_flag(
            "--out",
            "missing".into(),
            "name the sweep's directory with --out DIR",
        )
    })?;
    let shard = a.shard.as_deref().map(plan::parse_shard).transpose()?;
    let cpus = lbcs::affinity::allowed_cpus().unwrap_or_default();
    let jobs = match a.jobs {
        Some(0) => {
            return Err(bad_flag(
                "--jobs",
                "0 runs at a time".into(),
                "give --jobs 1 or more",
            ));
        }
        Some(j) => j,
        None => cpus.len().max(1),
    };
    if let Some(n) = a
        .chaos
        .filter(|n| !(1..=lbcs::scenario::MAX_CHAOS).contains(n))
    {
        return Err(bad_flag(
            "--chaos",
            format!("--chaos {n} is out of range"),
            "draw 1 to 100 random faults for each faulted twin",
        ));
    }
    let plan = Plan::build(&Request {
        scenario: a.scenario.as_deref(),
        sets: &a.sets,
        seeds: a.seeds.as_deref(),
        chaos: a.chaos,
    })?;
    let base_id = run_id_base(a.run_id.as_deref(), &plan)?;
    let manifest = Manifest::of(&plan, shard);
    claim(&out, &manifest, a.resume)?;
    let mut campaign = Campaign::new(&plan, &out, &base_id, shard);
    let todo = campaign.prepare(a.resume)?;
    campaign.write_table()?;
    if jobs > cpus.len() && !cpus.is_empty() {
        eprintln!(
            "sweep: --jobs {jobs} on {} CPU(s): concurrent runs share CPUs",
            cpus.len()
        );
    }
    let executor = Executor::new()?;
    let total = campaign.jobs.len();
    let (done, failed) = campaign.already_done();
    let mut progress = Progress::new(total, done, failed);
    let outcome = executor.run(
        &todo
            .iter()
            .map(|&j| campaign.jobs[j].job.clone())
            .collect::<Vec<_>>(),
        &cpus::slots(&cpus, jobs),
        &mut progress,
        |i, end| campaign.ended(todo[i], end),
    )?;
    let (executed, wall) = progress.finish();
    if let Err(f) = plot::draw(&out, &manifest, &campaign.table) {
        eprintln!("sweep: no plot: {}", f.message);
    }
    let minutes = wall.as_secs_f64() / 60.0;
    eprintln!(
        "sweep: {executed} runs in {:.1} s, {:.1} runs/min, {jobs} at a time; {} of {} rows in {}",
        wall.as_secs_f64(),
        if minutes > 0.0 {
            executed as f64 / minutes
        } else {
            0.0
        },
        campaign.table.rows.len(),
        campaign.points.len(),
        out.join(SWEEP_CSV).display()
    );
    if outcome.interrupted {
        eprintln!("sweep: interrupted; continue it with the same command and --resume");
        return Ok(exit::INTERRUPTED);
    }
    Ok(campaign.verdict())
}

/// The base of the runs' ids, checked so that every run's id is a valid one.
fn run_id_base(given: Option<&str>, plan: &Plan) -> Result<String, Failure> {
    let base = match given {
        Some(id) => id.to_string(),
        None => format!("sweep-{}-{:x}", &plan.identity[..8], std::process::id()),
    };
    let longest = format!("{base}-{}-chaos", plan.points.len());
    lbcs::cli::validate_run_id(&base)?;
    lbcs::cli::validate_run_id(&longest).map_err(|_| {
        bad_flag(
            "--run-id",
            format!("`{base}` is too long for the ids of its runs (`{longest}`)"),
            "use a shorter base: run ids have at most 96 characters",
        )
    })?;
    Ok(base)
}

/// Makes `out` this sweep's directory: refuses one that holds another sweep, or this one
/// without `--resume`.
fn claim(out: &Path, manifest: &Manifest, resume: bool) -> Result<(), Failure> {
    let held = Manifest::read(out)?;
    let fix_other =
        "choose another --out, or repeat that sweep's own scenario, --set, --seeds and --chaos";
    match (&held, resume) {
        (Some(h), _) if h.identity != manifest.identity => {
            return Err(bad_flag(
                "--out",
                format!(
                    "`{}` holds another sweep (identity {}, this one is {})",
                    out.display(),
                    h.identity,
                    manifest.identity
                ),
                fix_other,
            ));
        }
        (Some(h), true) if h.shard != manifest.shard => {
            return Err(bad_flag(
                "--out",
                format!(
                    "`{}` holds {} of this sweep, not {}",
                    out.display(),
                    h.share(),
                    manifest.share()
                ),
                "resume each shard in its own directory, with its own --shard",
            ));
        }
        (Some(_), false) => {
            return Err(bad_flag(
                "--out",
                format!("`{}` holds this sweep already", out.display()),
                "add --resume to continue it, or choose another --out",
            ));
        }
        (None, _) if out.join("runs").exists() => {
            return Err(bad_flag(
                "--out",
                format!(
                    "`{}` holds a `runs` directory but no sweep.json",
                    out.display()
                ),
                "choose another --out",
            ));
        }
        _ => {}
    }
    lbcs::cli::private_files();
    std::fs::create_dir_all(out).map_err(|e| io_failure("create directory", out, e))?;
    manifest.write(out)
}

/// One run of the campaign: which point, the job, and its record once it finished.
#[derive(Debug)]
struct CampaignJob {
    point: usize,
    twin: bool,
    job: Job,
    resolved: String,
    input: String,
    record: Option<Record>,
}

/// The sweep's own share of the plan, its runs and the table they fill.
#[derive(Debug)]
struct Campaign<'p> {
    plan: &'p Plan,
    out: PathBuf,
    /// The points of this shard (all without `--shard`).
    points: Vec<&'p Point>,
    jobs: Vec<CampaignJob>,
    table: Table,
    /// Why each point's chaos twin was not identical.
    differences: BTreeMap<usize, String>,
    swarms: Vec<String>,
}

impl<'p> Campaign<'p> {
    fn new(plan: &'p Plan, out: &Path, base_id: &str, shard: Option<Shard>) -> Campaign<'p> {
        let points: Vec<&Point> = plan
            .points
            .iter()
            .filter(|p| shard.is_none_or(|s| s.owns(p.index)))
            .collect();
        let mut jobs = Vec::new();
        for p in &points {
            let dir = out.join("runs").join(&p.name);
            jobs.push(CampaignJob {
                point: p.index,
                twin: false,
                job: Job {
                    dir: dir.clone(),
                    run_id: format!("{base_id}-{}", p.index),
                    chaos: None,
                },
                resolved: p.resolved.clone(),
                input: p.input.clone(),
                record: None,
            });
            if let (Some(n), Some(resolved)) = (plan.chaos, &p.chaos_resolved) {
                jobs.push(CampaignJob {
                    point: p.index,
                    twin: true,
                    job: Job {
                        dir: out.join("runs").join(format!("{}-chaos", p.name)),
                        run_id: format!("{base_id}-{}-chaos", p.index),
                        chaos: Some(n),
                    },
                    resolved: resolved.clone(),
                    input: p.input.clone(),
                    record: None,
                });
            }
        }
        // A swept seed is the table's `seed` column, which every row has anyway.
        let keys: Vec<String> = plan
            .dims
            .iter()
            .filter(|d| d.key != "seed")
            .map(|d| d.key.clone())
            .collect();
        let swarms = plan.swarm_names();
        Campaign {
            plan,
            out: out.to_path_buf(),
            points,
            jobs,
            table: Table::new(table::header(&keys, &swarms, plan.chaos.is_some())),
            differences: BTreeMap::new(),
            swarms,
        }
    }

    /// Takes every run `--resume` finds finished, prepares the directories of the rest, and
    /// returns the jobs to run.
    fn prepare(&mut self, resume: bool) -> Result<Vec<usize>, Failure> {
        let mut todo = Vec::new();
        for (j, cj) in self.jobs.iter_mut().enumerate() {
            cj.record = match resume {
                true => record::finished(&cj.job.dir, &cj.resolved),
                false => None,
            };
            if cj.record.is_none() {
                record::prepare(&cj.job.dir, &cj.input)?;
                todo.push(j);
            }
        }
        let points: Vec<usize> = self.points.iter().map(|p| p.index).collect();
        for index in points {
            self.fill_row(index);
        }
        Ok(todo)
    }

    /// Runs done and failed before this invocation started any.
    fn already_done(&self) -> (usize, usize) {
        let done = self.jobs.iter().filter_map(|j| j.record.as_ref());
        let failed = done.clone().filter(|r| !r.ok()).count();
        (done.count(), failed)
    }

    /// A run ended: its record, the row once its point is complete, the table rewritten.
    fn ended(&mut self, j: usize, end: End) -> Result<(bool, String), Failure> {
        let cj = &self.jobs[j];
        let name = cj
            .job
            .dir
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let code = match end {
            End::Interrupted => return Ok((false, format!("  {name}: interrupted, not finished"))),
            End::Exited(code) => code,
        };
        let rec = record::finish(&cj.job.dir, &cj.job.run_id, code)?;
        let verdict = rec
            .verdict()
            .map_or("no summary".into(), |v| format!("{v:?}").to_lowercase());
        let l_final = rec
            .summary
            .as_ref()
            .map_or(String::new(), |s| format!(", L_final {:.6e}", s.l_final));
        let ok = rec.ok();
        let point = cj.point;
        self.jobs[j].record = Some(rec);
        self.fill_row(point);
        self.write_table()?;
        let mut line = format!("  {name}: {verdict} (exit {code}){l_final}");
        // The second of a point's two runs completes its row.
        let twin_done = self.plan.chaos.is_some() && self.table.rows.contains_key(&point);
        match self.differences.get(&point) {
            Some(why) if twin_done => line.push_str(&format!("; logs NOT identical: {why}")),
            None if twin_done => line.push_str("; logs identical to the fault-free run's"),
            _ => {}
        }
        Ok((ok, line))
    }

    /// The row of point `index`, if all of its runs are done.
    fn fill_row(&mut self, index: usize) {
        let runs: Vec<&CampaignJob> = self.jobs.iter().filter(|j| j.point == index).collect();
        let plain = runs
            .iter()
            .find(|j| !j.twin)
            .and_then(|j| j.record.as_ref());
        let twin = runs.iter().find(|j| j.twin);
        let Some(plain) = plain else { return };
        let twin = match twin {
            None => None,
            Some(t) => match &t.record {
                None => return,
                Some(rec) => {
                    let plain_dir = &runs.iter().find(|j| !j.twin).map(|j| j.job.dir.clone());
                    let same = plain_dir
                        .as_ref()
                        .map_or(Err("no fault-free run".to_string()), |d| {
                            record::compare_logs(d, &t.job.dir)
                        });
                    if let Err(why) = &same {
                        self.differences.insert(index, why.clone());
                    }
                    Some((rec, same.is_ok()))
                }
            },
        };
        let p = &self.plan.points[index];
        let row = table::row(&table::RowInput {
            index,
            run: &p.name,
            values: self
                .plan
                .dims
                .iter()
                .zip(&p.coords)
                .filter(|(d, _)| d.key != "seed")
                .map(|(d, &i)| d.texts[i].clone())
                .collect(),
            seed: p.seed,
            swarms: &self.swarms,
            plain,
            twin,
        });
        self.table.rows.insert(index, row);
    }

    fn write_table(&self) -> Result<(), Failure> {
        self.table.write(&self.out.join(SWEEP_CSV))
    }

    /// 0 when every point has a row and every row is a success, else 1 with the list.
    fn verdict(&self) -> i32 {
        let missing: Vec<&str> = self
            .points
            .iter()
            .filter(|p| !self.table.rows.contains_key(&p.index))
            .map(|p| p.name.as_str())
            .collect();
        let failed: Vec<String> = self
            .table
            .rows
            .values()
            .filter(|r| !self.table.row_ok(r))
            .map(|r| describe_failure(&self.table, r, self.differences.get(&index_of(r))))
            .collect();
        if !missing.is_empty() {
            eprintln!(
                "sweep: {} run(s) did not finish (interrupted from outside): {}; run them with --resume",
                missing.len(),
                list(&missing.iter().map(|s| s.to_string()).collect::<Vec<_>>())
            );
        }
        if !failed.is_empty() {
            eprintln!(
                "sweep: {} of {} rows failed: {}",
                failed.len(),
                self.table.rows.len(),
                list(&failed)
            );
        }
        match missing.is_empty() && failed.is_empty() {
            true => exit::OK,
            false => exit::VERDICT_FAILED,
        }
    }
}

fn index_of(row: &[String]) -> usize {
    row.first()
        .and_then(|i| i.parse().ok())
        .unwrap_or(usize::MAX)
}

/// `003-alpha_25 (verdict failed, exit 1)` or `… (faulted twin not identical: …)`.
pub(crate) fn describe_failure(t: &Table, row: &[String], why: Option<&String>) -> String {
    let mut parts = Vec::new();
    if t.field(row, "verdict") != "ok" || t.field(row, "exit_code") != "0" {
        parts.push(format!(
            "verdict {}, exit {}",
            t.field(row, "verdict"),
            t.field(row, "exit_code")
        ));
    }
    if t.column("identical").is_some() {
        if t.field(row, "chaos_verdict") != "ok" || t.field(row, "chaos_exit_code") != "0" {
            parts.push(format!(
                "faulted twin verdict {}, exit {}",
                t.field(row, "chaos_verdict"),
                t.field(row, "chaos_exit_code")
            ));
        }
        if t.field(row, "identical") != "true" {
            parts.push(match why {
                Some(w) => format!("faulted twin not identical: {w}"),
                None => "faulted twin not identical".into(),
            });
        }
    }
    format!("{} ({})", t.field(row, "run"), parts.join("; "))
}

/// At most 20 items, then how many more.
pub(crate) fn list(items: &[String]) -> String {
    let shown: Vec<&str> = items.iter().take(20).map(String::as_str).collect();
    match items.len() > 20 {
        true => format!("{} and {} more", shown.join(", "), items.len() - 20),
        false => shown.join(", "),
    }
}
