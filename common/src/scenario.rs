//! The scenario file of DESIGN §3: parsing with serde, defaults, validation with messages that
//! name the file, the field and its line:column (DESIGN §4), seeded start sampling, and the
//! resolved scenario that reproduces a run exactly.

use std::fmt::Write as _;
use std::ops::Range;
use std::path::Path;

use nalgebra::Vector2;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::Failure;
use crate::model::{Gains, Model, Obstacle, SwarmParams, SwarmPositions};

/// The embedded paper scenario (DESIGN §2), with comments; `lbcs-world scenario` prints it.
pub const PAPER_TOML: &str = include_str!("paper.toml");

/// Upper bound of the lockstep window (rounds agents may run ahead of the monitor).
pub const MAX_WINDOW: u64 = 4096;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    #[serde(default = "default_name")]
    pub name: String,
    #[serde(default = "default_seed")]
    pub seed: u64,
    #[serde(default)]
    pub time: TimeSpec,
    #[serde(default)]
    pub lockstep: LockstepSpec,
    pub swarm: Vec<SwarmSpec>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obstacle: Vec<ObstacleSpec>,
    #[serde(default)]
    pub monitor: MonitorSpec,
    #[serde(default)]
    pub supervision: SupervisionSpec,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fault: Vec<FaultSpec>,
}

fn default_name() -> String {
    "scenario".into()
}

fn default_seed() -> u64 {
    1
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    Euler,
    Rk4,
    Dopri5,
}

impl Integrator {
    pub fn name(self) -> &'static str {
        match self {
            Integrator::Euler => "euler",
            Integrator::Rk4 => "rk4",
            Integrator::Dopri5 => "dopri5",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "euler" => Some(Integrator::Euler),
            "rk4" => Some(Integrator::Rk4),
            "dopri5" => Some(Integrator::Dopri5),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeSpec {
    pub t_end: f64,
    pub dt: f64,
    pub integrator: Integrator,
    pub rtol: f64,
    pub atol: f64,
}

impl Default for TimeSpec {
    fn default() -> Self {
        TimeSpec {
            t_end: 800.0,
            dt: 0.05,
            integrator: Integrator::Rk4,
            rtol: 1e-9,
            atol: 1e-9,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockstepSpec {
    /// Rounds the agents may run ahead of the monitor; 1 is a strict barrier.
    pub window: u64,
}

impl Default for LockstepSpec {
    fn default() -> Self {
        LockstepSpec { window: 16 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwarmSpec {
    pub name: String,
    pub count: usize,
    #[serde(default = "default_radius")]
    pub radius: f64,
    pub target: TargetSpec,
    pub start: StartSpec,
    #[serde(default = "default_gains")]
    pub gains: GainsSpec,
}

fn default_radius() -> f64 {
    0.5
}

fn default_gains() -> GainsSpec {
    GainsSpec::default()
}

/// Gains as written in a file: each one defaults to the paper's value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GainsSpec {
    pub alpha: f64,
    pub beta: f64,
    pub gamma: f64,
    pub lambda: f64,
    pub eta: f64,
    pub mu: f64,
    pub phi: f64,
}

impl Default for GainsSpec {
    fn default() -> Self {
        let g = Gains::PAPER;
        GainsSpec {
            alpha: g.alpha,
            beta: g.beta,
            gamma: g.gamma,
            lambda: g.lambda,
            eta: g.eta,
            mu: g.mu,
            phi: g.phi,
        }
    }
}

impl From<GainsSpec> for Gains {
    fn from(g: GainsSpec) -> Self {
        Gains {
            alpha: g.alpha,
            beta: g.beta,
            gamma: g.gamma,
            lambda: g.lambda,
            eta: g.eta,
            mu: g.mu,
            phi: g.phi,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    pub center: [f64; 2],
    #[serde(default = "default_radius")]
    pub radius: f64,
}

/// Either a box to sample from or explicit positions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartSpec {
    #[serde(rename = "box", default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<[[f64; 2]; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_separation: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub positions: Option<Vec<[f64; 2]>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    pub center: [f64; 2],
    pub radius: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnViolation {
    Abort,
    Continue,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorSpec {
    pub trajectory_every: u64,
    pub lyapunov_tolerance: f64,
    pub on_violation: OnViolation,
    /// Times of the panels of `positions.png`; resolved to [`default_snapshots`] when left out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub snapshots: Option<Vec<f64>>,
}

/// The paper's snapshot times (its Figs. 3 and 6: t = 0, 22, 113) and the end of the run.
pub fn default_snapshots(t_end: f64) -> Vec<f64> {
    let mut times: Vec<f64> = [0.0, 22.0, 113.0]
        .into_iter()
        .filter(|&t| t < t_end)
        .collect();
    times.push(t_end);
    times
}

/// Most panels `positions.png` draws.
pub const MAX_SNAPSHOTS: usize = 12;

impl Default for MonitorSpec {
    fn default() -> Self {
        MonitorSpec {
            trajectory_every: 20,
            lyapunov_tolerance: 1e-9,
            on_violation: OnViolation::Abort,
            snapshots: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    OnFailure,
}

impl RestartPolicy {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "never" => Some(RestartPolicy::Never),
            "on-failure" => Some(RestartPolicy::OnFailure),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisionSpec {
    pub restart: RestartPolicy,
    pub max_restarts: u32,
    pub startup_timeout_ms: u64,
    pub stall_timeout_ms: u64,
}

impl Default for SupervisionSpec {
    fn default() -> Self {
        SupervisionSpec {
            restart: RestartPolicy::OnFailure,
            max_restarts: 3,
            startup_timeout_ms: 5000,
            stall_timeout_ms: 2000,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultAction {
    Kill,
    Term,
    Stop,
    Delay,
    Drop,
    Nan,
    Panic,
}

impl FaultAction {
    pub const ALL: [(&'static str, FaultAction); 7] = [
        ("kill", FaultAction::Kill),
        ("term", FaultAction::Term),
        ("stop", FaultAction::Stop),
        ("delay", FaultAction::Delay),
        ("drop", FaultAction::Drop),
        ("nan", FaultAction::Nan),
        ("panic", FaultAction::Panic),
    ];

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.iter().find(|(n, _)| *n == s).map(|(_, a)| *a)
    }

    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(_, a)| *a == self)
            .map_or("?", |(n, _)| n)
    }

    fn needs_duration(self) -> bool {
        matches!(self, FaultAction::Stop | FaultAction::Delay)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// Once the monitor has logged this step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_step: Option<u64>,
    /// Or (kill, term and stop only) once the monitor has logged every state labelled below
    /// this round: with `window = 1` the target is then within a round of it, so a fault can
    /// hit a chosen stage of a step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_round: Option<u64>,
    pub target: String,
    pub action: FaultAction,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_ms: Option<u64>,
}

/// Which process a fault is aimed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultTarget {
    Agent(usize),
    Monitor,
    World,
}

/// Command-line values that override the file (DESIGN §5).
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub dt: Option<f64>,
    pub t_end: Option<f64>,
    pub integrator: Option<String>,
    pub restart: Option<String>,
    pub window: Option<u64>,
    pub faults: Vec<String>,
    /// `--chaos N`: N random faults drawn from the scenario's seed.
    pub chaos: Option<u32>,
}

/// Where a scenario came from, for messages.
#[derive(Debug, Clone)]
pub enum Source {
    Embedded,
    File(String),
}

impl Source {
    fn label(&self) -> String {
        match self {
            Source::Embedded => "the embedded paper scenario".into(),
            Source::File(p) => format!("`{p}`"),
        }
    }
}

/// A validated scenario with its start positions resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    /// The scenario with every default filled in and starts written as `positions`.
    pub scenario: Scenario,
    pub model: Model,
    pub start: Vec<SwarmPositions>,
}

impl Resolved {
    /// The resolved scenario as TOML: passed back in, it reproduces the run exactly.
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(&self.scenario).unwrap_or_else(|e| {
            // Serialising plain data cannot fail; keep the reason if it ever does.
            format!("# could not serialise the scenario: {e}\n")
        });
        format!(
            "# Resolved scenario written by lbcs {}: every default filled in, start positions\n\
             # sampled. Pass it back to `lbcs-world run` or `reference` to repeat the run exactly.\n{body}",
            env!("CARGO_PKG_VERSION")
        )
    }

    /// Number of fixed steps (euler, rk4); for dopri5 the step count is not known in advance.
    pub fn fixed_steps(&self) -> u64 {
        fixed_steps(&self.scenario.time)
    }

    pub fn swarm_index(&self, name_or_index: &str) -> Option<usize> {
        swarm_index(&self.scenario.swarm, name_or_index)
    }

    pub fn fault_target(&self, f: &FaultSpec) -> Option<FaultTarget> {
        fault_target(&self.scenario.swarm, &f.target)
    }
}

fn fixed_steps(t: &TimeSpec) -> u64 {
    (t.t_end / t.dt).round().max(1.0) as u64
}

fn swarm_index(swarms: &[SwarmSpec], name_or_index: &str) -> Option<usize> {
    if let Some(k) = swarms.iter().position(|s| s.name == name_or_index) {
        return Some(k);
    }
    name_or_index
        .parse::<usize>()
        .ok()
        .filter(|&k| k < swarms.len())
}

fn fault_target(swarms: &[SwarmSpec], target: &str) -> Option<FaultTarget> {
    match target {
        "monitor" => Some(FaultTarget::Monitor),
        "world" => Some(FaultTarget::World),
        _ => target
            .strip_prefix("agent:")
            .and_then(|s| swarm_index(swarms, s))
            .map(FaultTarget::Agent),
    }
}

/// One step of a path to a value in the TOML document.
#[derive(Debug, Clone, PartialEq)]
pub enum Seg {
    Key(&'static str),
    Index(usize),
}

/// A problem found in a scenario: where, what, and how to fix it.
#[derive(Debug, Clone)]
struct Problem {
    path: Vec<Seg>,
    /// Set when the value came from a command-line flag.
    flag: Option<&'static str>,
    /// Other fields that share the blame (`dt` for "t_end is not a multiple of dt"): when one
    /// of them came from a flag and `path` did not, the message names that flag.
    related: Vec<Vec<Seg>>,
    what: String,
    fix: Option<String>,
}

fn path_text(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Index(i) => {
                let _ = write!(s, "[{i}]");
            }
        }
    }
    s
}

/// Loads, validates and resolves a scenario file, or the embedded paper scenario for `None`.
pub fn load(path: Option<&Path>, overrides: &Overrides) -> Result<Resolved, Failure> {
    let (text, source) = match path {
        None => (PAPER_TOML.to_string(), Source::Embedded),
        Some(p) => (read_scenario(p)?, Source::File(p.display().to_string())),
    };
    parse(&text, source, overrides)
}

/// Reads a scenario file as UTF-8 text, with a message that says why it cannot be read.
fn read_scenario(p: &Path) -> Result<String, Failure> {
    let fail = |why: String| {
        Failure::bad_input(format!(
            "error: cannot read scenario file `{}`: {why}\n  fix: check the path, or omit it to run the embedded paper scenario",
            p.display()
        ))
    };
    if p.is_dir() {
        return Err(fail("it is a directory, not a file".into()));
    }
    let bytes = std::fs::read(p).map_err(|e| fail(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| {
        let bytes = e.as_bytes();
        let valid = e.utf8_error().valid_up_to();
        let before = String::from_utf8_lossy(&bytes[..valid]);
        let (l, c) = line_col(&before, before.len());
        Failure::bad_input(format!(
            "error: scenario `{}`, line {l}, column {c}: the file is not UTF-8 text (invalid byte 0x{:02x})\n  fix: save the scenario as UTF-8 TOML",
            p.display(),
            bytes[valid]
        ))
    })
}

/// Parses, validates and resolves scenario text.
pub fn parse(text: &str, source: Source, overrides: &Overrides) -> Result<Resolved, Failure> {
    let mut scenario: Scenario = toml::from_str(text)
        .map_err(|e| Failure::bad_input(render_toml_error(text, &source, &e)))?;
    let mut from_flag: Vec<(Vec<Seg>, &'static str)> = Vec::new();
    if let Err(p) = apply_overrides(&mut scenario, overrides, &mut from_flag) {
        return Err(Failure::bad_input(render_problem(text, &source, &p)));
    }
    let flag_of = |path: &[Seg]| {
        from_flag
            .iter()
            .find(|(prefix, _)| path.starts_with(prefix))
            .map(|(_, flag)| *flag)
    };
    let problem = |mut p: Problem| {
        if let Some(flag) = flag_of(&p.path) {
            p.flag = Some(flag);
        } else if let Some((path, flag)) = p
            .related
            .iter()
            .find_map(|r| flag_of(r).map(|f| (r.clone(), f)))
        {
            // The file's value is fine on its own; the flag's value makes it wrong.
            p.path = path;
            p.flag = Some(flag);
        }
        Failure::bad_input(render_problem(text, &source, &p))
    };
    validate(&scenario).map_err(problem)?;
    resolve(scenario).map_err(problem)
}

fn apply_overrides(
    s: &mut Scenario,
    o: &Overrides,
    from_flag: &mut Vec<(Vec<Seg>, &'static str)>,
) -> Result<(), Problem> {
    let flag_problem = |flag: &'static str, path: Vec<Seg>, what: String, fix: &str| Problem {
        path,
        flag: Some(flag),
        related: Vec::new(),
        what,
        fix: Some(fix.to_string()),
    };
    if let Some(dt) = o.dt {
        s.time.dt = dt;
        from_flag.push((vec![Seg::Key("time"), Seg::Key("dt")], "--dt"));
    }
    if let Some(t) = o.t_end {
        s.time.t_end = t;
        from_flag.push((vec![Seg::Key("time"), Seg::Key("t_end")], "--t-end"));
    }
    if let Some(name) = &o.integrator {
        s.time.integrator = Integrator::parse(name).ok_or_else(|| {
            flag_problem(
                "--integrator",
                vec![Seg::Key("time"), Seg::Key("integrator")],
                format!("unknown integrator `{name}`"),
                "use one of euler, rk4, dopri5",
            )
        })?;
    }
    if let Some(r) = &o.restart {
        s.supervision.restart = RestartPolicy::parse(r).ok_or_else(|| {
            flag_problem(
                "--restart",
                vec![Seg::Key("supervision"), Seg::Key("restart")],
                format!("unknown restart policy `{r}`"),
                "use never or on-failure",
            )
        })?;
    }
    if let Some(w) = o.window {
        s.lockstep.window = w;
        from_flag.push((vec![Seg::Key("lockstep"), Seg::Key("window")], "--window"));
    }
    for (i, text) in o.faults.iter().enumerate() {
        let fault = parse_fault_flag(text).map_err(|what| {
            flag_problem(
                "--fault",
                vec![Seg::Key("fault"), Seg::Index(s.fault.len())],
                format!("fault #{} `{text}`: {what}", i + 1),
                "write it as \"ACTION TARGET at_step=N|at_round=R [duration_ms=MS]\", e.g. \"kill agent:red at_step=500\"",
            )
        })?;
        from_flag.push((
            vec![Seg::Key("fault"), Seg::Index(s.fault.len())],
            "--fault",
        ));
        s.fault.push(fault);
    }
    if let Some(n) = o.chaos {
        if !(1..=MAX_CHAOS).contains(&n) {
            return Err(flag_problem(
                "--chaos",
                vec![Seg::Key("fault")],
                format!("--chaos {n} is out of range"),
                "draw 1 to 100 random faults",
            ));
        }
        for f in chaos_faults(s, n) {
            from_flag.push((
                vec![Seg::Key("fault"), Seg::Index(s.fault.len())],
                "--chaos",
            ));
            s.fault.push(f);
        }
    }
    Ok(())
}

/// Most random faults `--chaos` draws.
pub const MAX_CHAOS: u32 = 100;

/// `n` faults drawn from the scenario's seed on a stream of their own (the same seed gives
/// the same faults; they land in the resolved scenario, which repeats them). Each is one the
/// run survives unchanged — kill, term, a short stop or a panic of an agent or the monitor,
/// or a delay — at a step in the first 90 % of the run.
pub fn chaos_faults(s: &Scenario, n: u32) -> Vec<FaultSpec> {
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    rng.set_stream(u64::MAX - 1);
    let mut pick = |below: u64| rng.next_u64() % below.max(1);
    let steps = fixed_steps(&s.time);
    let swarms = s.swarm.len() as u64;
    let stop_ms = (s.supervision.stall_timeout_ms / 4).max(1);
    (0..n)
        .map(|_| {
            let (action, duration_ms) = match pick(5) {
                0 => (FaultAction::Kill, None),
                1 => (FaultAction::Term, None),
                2 => (FaultAction::Stop, Some(stop_ms)),
                3 => (FaultAction::Panic, None),
                _ => (FaultAction::Delay, Some(50)),
            };
            let agents_only = matches!(action, FaultAction::Panic | FaultAction::Delay);
            let k = pick(if agents_only { swarms } else { swarms + 1 });
            let target = if k == swarms {
                "monitor".to_string()
            } else {
                format!("agent:{}", s.swarm[k as usize].name)
            };
            FaultSpec {
                at_step: Some(1 + pick((steps * 9 / 10).max(1))),
                at_round: None,
                target,
                action,
                duration_ms,
            }
        })
        .collect()
}

/// Parses `--fault "kill agent:red at_step=500 [duration_ms=300]"` (or `at_round=R`).
pub fn parse_fault_flag(text: &str) -> Result<FaultSpec, String> {
    let mut words = text.split_whitespace();
    let action_word = words.next().ok_or("it is empty")?;
    let action = FaultAction::parse(action_word).ok_or_else(|| {
        format!(
            "unknown action `{action_word}` (expected kill, term, stop, delay, drop, nan or panic)"
        )
    })?;
    let target = words.next().ok_or("the target is missing")?.to_string();
    let mut at_step = None;
    let mut at_round = None;
    let mut duration_ms = None;
    for w in words {
        let (k, v) = w
            .split_once('=')
            .ok_or_else(|| format!("`{w}` is not KEY=VALUE"))?;
        let n: u64 = v
            .parse()
            .map_err(|_| format!("`{k}` must be a whole number, got `{v}`"))?;
        match k {
            "at_step" => at_step = Some(n),
            "at_round" => at_round = Some(n),
            "duration_ms" => duration_ms = Some(n),
            _ => {
                return Err(format!(
                    "unknown key `{k}` (expected at_step, at_round or duration_ms)"
                ));
            }
        }
    }
    Ok(FaultSpec {
        at_step,
        at_round,
        target,
        action,
        duration_ms,
    })
}

fn problem(path: Vec<Seg>, what: impl Into<String>, fix: impl Into<String>) -> Problem {
    Problem {
        path,
        flag: None,
        related: Vec::new(),
        what: what.into(),
        fix: Some(fix.into()),
    }
}

/// A round step at most `dt` that divides `t_end` (1, 2, 2.5, 4 or 5 times a power of ten, if
/// one is within a factor 10 of `dt`), else t_end / ⌈t_end / dt⌉.
fn dividing_dt(t_end: f64, dt: f64) -> f64 {
    let decade = 10f64.powi(dt.log10().floor() as i32);
    for scale in [decade, decade / 10.0] {
        for m in [5.0, 4.0, 2.5, 2.0, 1.0] {
            let c = m * scale;
            let steps = (t_end / c).round();
            if c <= dt && steps >= 1.0 && (steps * c - t_end).abs() <= 1e-9 * t_end {
                return c;
            }
        }
    }
    t_end / (t_end / dt).ceil()
}

/// A number for a message: rounded to 10 significant digits, so that 0.8999999999999999
/// reads as 0.9.
fn nice(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let rounded: f64 = format!("{v:.9e}").parse().unwrap_or(v);
    rounded.to_string()
}

fn check_finite_pos(path: Vec<Seg>, v: f64, name: &str) -> Result<(), Problem> {
    if !v.is_finite() || v <= 0.0 {
        return Err(problem(
            path,
            format!("{name} must be a finite number > 0, got {v}"),
            format!("give {name} a positive value"),
        ));
    }
    Ok(())
}

fn check_point(path: Vec<Seg>, p: [f64; 2]) -> Result<(), Problem> {
    if !(p[0].is_finite() && p[1].is_finite()) {
        return Err(problem(
            path,
            format!("coordinates must be finite, got [{}, {}]", p[0], p[1]),
            "write both coordinates as finite numbers",
        ));
    }
    Ok(())
}

fn validate(s: &Scenario) -> Result<(), Problem> {
    use Seg::{Index, Key};
    let t = &s.time;
    check_finite_pos(vec![Key("time"), Key("t_end")], t.t_end, "t_end")?;
    check_finite_pos(vec![Key("time"), Key("dt")], t.dt, "dt")?;
    if t.dt > t.t_end {
        return Err(Problem {
            related: vec![vec![Key("time"), Key("t_end")]],
            ..problem(
                vec![Key("time"), Key("dt")],
                format!(
                    "dt = {} is larger than t_end = {}: the run would not have one whole step",
                    t.dt, t.t_end
                ),
                "make dt at most t_end (or t_end at least dt)",
            )
        });
    }
    if t.integrator == Integrator::Dopri5 {
        check_finite_pos(vec![Key("time"), Key("rtol")], t.rtol, "rtol")?;
        check_finite_pos(vec![Key("time"), Key("atol")], t.atol, "atol")?;
    } else {
        let steps = fixed_steps(t);
        if ((steps as f64) * t.dt - t.t_end).abs() > 1e-9 * t.t_end {
            let ratio = t.t_end / t.dt;
            let below = (ratio.floor().max(1.0)) * t.dt;
            let above = (ratio.floor().max(1.0) + 1.0) * t.dt;
            let dt_fit = dividing_dt(t.t_end, t.dt);
            return Err(Problem {
                related: vec![vec![Key("time"), Key("dt")]],
                ..problem(
                    vec![Key("time"), Key("t_end")],
                    format!(
                        "t_end = {} is not a whole number of steps of dt = {} (t_end / dt = {})",
                        t.t_end,
                        t.dt,
                        nice(ratio)
                    ),
                    format!(
                        "use t_end = {} or {}, or a dt that divides t_end (such as {})",
                        nice(below),
                        nice(above),
                        nice(dt_fit)
                    ),
                )
            });
        }
        if steps > 1 << 40 {
            return Err(problem(
                vec![Key("time"), Key("dt")],
                format!("t_end / dt = {steps} steps is more than lbcs can log"),
                "use a larger dt",
            ));
        }
    }
    if s.lockstep.window == 0 || s.lockstep.window > MAX_WINDOW {
        return Err(problem(
            vec![Key("lockstep"), Key("window")],
            format!(
                "window must be between 1 and {MAX_WINDOW}, got {}",
                s.lockstep.window
            ),
            "use 1 for a strict barrier or a few dozen rounds for throughput",
        ));
    }
    if s.swarm.is_empty() {
        return Err(problem(
            vec![Key("swarm")],
            "there is no swarm",
            "add at least one [[swarm]] table (see `lbcs-world scenario`)",
        ));
    }
    for (k, sw) in s.swarm.iter().enumerate() {
        let at = |key: &'static str| vec![Key("swarm"), Index(k), Key(key)];
        let valid_name = !sw.name.is_empty()
            && sw.name.len() <= 32
            && sw
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
        if !valid_name {
            return Err(problem(
                at("name"),
                format!("swarm name `{}` is not usable", sw.name),
                "use 1 to 32 characters from A-Z a-z 0-9 _ - .",
            ));
        }
        if sw.name.parse::<usize>().is_ok() {
            return Err(problem(
                at("name"),
                format!(
                    "swarm name `{}` is a number, which reads as a swarm index",
                    sw.name
                ),
                "start the name with a letter",
            ));
        }
        if let Some(first) = s.swarm[..k].iter().position(|o| o.name == sw.name) {
            return Err(problem(
                at("name"),
                format!("swarm name `{}` is already used by swarm[{first}]", sw.name),
                "give every swarm its own name",
            ));
        }
        if sw.count == 0 {
            return Err(problem(
                at("count"),
                "count must be at least 1, got 0",
                "give the swarm one or more individuals",
            ));
        }
        if sw.count > 1 << 20 {
            return Err(problem(
                at("count"),
                format!(
                    "count = {} is more than lbcs supports per swarm (1048576)",
                    sw.count
                ),
                "split the individuals over several swarms",
            ));
        }
        check_finite_pos(at("radius"), sw.radius, "radius")?;
        check_point(
            vec![Key("swarm"), Index(k), Key("target"), Key("center")],
            sw.target.center,
        )?;
        check_finite_pos(
            vec![Key("swarm"), Index(k), Key("target"), Key("radius")],
            sw.target.radius,
            "the target radius",
        )?;
        let g = &sw.gains;
        let gain_path = |key: &'static str| vec![Key("swarm"), Index(k), Key("gains"), Key(key)];
        for (key, v) in [
            ("alpha", g.alpha),
            ("beta", g.beta),
            ("gamma", g.gamma),
            ("lambda", g.lambda),
            ("eta", g.eta),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(problem(
                    gain_path(key),
                    format!("gain {key} must be a finite number ≥ 0, got {v}"),
                    format!("set {key} to 0 or a positive value"),
                ));
            }
        }
        for (key, v) in [("mu", g.mu), ("phi", g.phi)] {
            if !v.is_finite() || v <= 0.0 {
                return Err(problem(
                    gain_path(key),
                    format!("gain {key} must be a finite number > 0, got {v}"),
                    format!("set {key} to a positive value (the paper uses 0.001)"),
                ));
            }
        }
        let start = |key: &'static str| vec![Key("swarm"), Index(k), Key("start"), Key(key)];
        match (&sw.start.bbox, &sw.start.positions) {
            (Some(_), Some(_)) => {
                return Err(problem(
                    start("positions"),
                    "start has both `box` and `positions`",
                    "keep one of them",
                ));
            }
            (None, None) => {
                return Err(problem(
                    vec![Key("swarm"), Index(k), Key("start")],
                    "start has neither `box` nor `positions`",
                    "write start = { box = [[x0, y0], [x1, y1]], min_separation = 3.0 } or start = { positions = [[x, y], ...] }",
                ));
            }
            (Some(b), None) => {
                check_point(start("box"), b[0])?;
                check_point(start("box"), b[1])?;
                if !(b[0][0] < b[1][0] && b[0][1] < b[1][1]) {
                    return Err(problem(
                        start("box"),
                        format!(
                            "box [[{}, {}], [{}, {}]] is empty: the first corner must be below and left of the second",
                            b[0][0], b[0][1], b[1][0], b[1][1]
                        ),
                        "write box = [[x_min, y_min], [x_max, y_max]]",
                    ));
                }
                let sep = sw.start.min_separation.unwrap_or(2.0 * sw.radius * 1.5);
                if !sep.is_finite() || sep <= 2.0 * sw.radius {
                    return Err(problem(
                        start("min_separation"),
                        format!(
                            "min_separation = {sep} does not exceed the disk diameter 2 × radius = {}, so sampled individuals could overlap",
                            2.0 * sw.radius
                        ),
                        format!("use min_separation > {}", 2.0 * sw.radius),
                    ));
                }
            }
            (None, Some(ps)) => {
                if sw.start.min_separation.is_some() {
                    return Err(problem(
                        start("min_separation"),
                        "min_separation applies to a `box` start only",
                        "remove min_separation or sample from a box",
                    ));
                }
                if ps.len() != sw.count {
                    return Err(problem(
                        start("positions"),
                        format!("{} positions are given but count = {}", ps.len(), sw.count),
                        "give exactly `count` positions, or change count",
                    ));
                }
                for (i, p) in ps.iter().enumerate() {
                    check_point(
                        vec![
                            Key("swarm"),
                            Index(k),
                            Key("start"),
                            Key("positions"),
                            Index(i),
                        ],
                        *p,
                    )?;
                }
            }
        }
    }
    for (o, ob) in s.obstacle.iter().enumerate() {
        check_point(vec![Key("obstacle"), Index(o), Key("center")], ob.center)?;
        check_finite_pos(
            vec![Key("obstacle"), Index(o), Key("radius")],
            ob.radius,
            "the obstacle radius",
        )?;
    }
    let m = &s.monitor;
    if m.trajectory_every == 0 {
        return Err(problem(
            vec![Key("monitor"), Key("trajectory_every")],
            "trajectory_every must be at least 1",
            "use 1 to write positions at every step",
        ));
    }
    if !m.lyapunov_tolerance.is_finite() || m.lyapunov_tolerance < 0.0 {
        return Err(problem(
            vec![Key("monitor"), Key("lyapunov_tolerance")],
            format!(
                "lyapunov_tolerance must be a finite number ≥ 0, got {}",
                m.lyapunov_tolerance
            ),
            "use a small relative tolerance such as 1e-9",
        ));
    }
    if let Some(times) = &m.snapshots {
        if times.is_empty() || times.len() > MAX_SNAPSHOTS {
            return Err(problem(
                vec![Key("monitor"), Key("snapshots")],
                format!(
                    "snapshots must list 1 to {MAX_SNAPSHOTS} times, got {}",
                    times.len()
                ),
                format!(
                    "leave it out for the default {:?}",
                    default_snapshots(s.time.t_end)
                ),
            ));
        }
        for (i, &t) in times.iter().enumerate() {
            if !t.is_finite() || t < 0.0 || t > s.time.t_end {
                return Err(problem(
                    vec![Key("monitor"), Key("snapshots"), Index(i)],
                    format!(
                        "snapshot time {t} is outside the run [0, t_end = {}]",
                        s.time.t_end
                    ),
                    "use times between 0 and t_end",
                ));
            }
        }
    }
    let sup = &s.supervision;
    for (key, v) in [
        ("startup_timeout_ms", sup.startup_timeout_ms),
        ("stall_timeout_ms", sup.stall_timeout_ms),
    ] {
        if v == 0 || v > 3_600_000 {
            return Err(problem(
                vec![Key("supervision"), Key(key)],
                format!("{key} must be between 1 and 3600000 ms, got {v}"),
                "use a few thousand milliseconds",
            ));
        }
    }
    if sup.max_restarts > 1000 {
        return Err(problem(
            vec![Key("supervision"), Key("max_restarts")],
            format!(
                "max_restarts must be at most 1000, got {}",
                sup.max_restarts
            ),
            "use a small number such as 3",
        ));
    }
    let steps = (t.integrator != Integrator::Dopri5).then(|| fixed_steps(t));
    for (i, f) in s.fault.iter().enumerate() {
        let at = |key: &'static str| vec![Key("fault"), Index(i), Key(key)];
        if fault_target(&s.swarm, &f.target).is_none() {
            let names: Vec<String> = s
                .swarm
                .iter()
                .map(|w| format!("agent:{}", w.name))
                .collect();
            let indices = match s.swarm.len() {
                1 => "agent:0".to_string(),
                n => format!("agent:0 … agent:{}", n - 1),
            };
            return Err(problem(
                at("target"),
                format!(
                    "fault target `{}` names no process of this run (its swarms are {})",
                    f.target,
                    names.join(", ")
                ),
                format!(
                    "use one of {}, {indices}, monitor or world",
                    names.join(", ")
                ),
            ));
        }
        match (f.at_step, f.at_round) {
            (None, None) => {
                return Err(problem(
                    vec![Key("fault"), Index(i)],
                    "the fault says neither when (at_step) nor at which round (at_round)",
                    "add at_step = N (or at_round = R for kill, term and stop)",
                ));
            }
            (Some(_), Some(_)) => {
                return Err(problem(
                    at("at_round"),
                    "the fault has both at_step and at_round",
                    "keep one of them",
                ));
            }
            (None, Some(_))
                if !matches!(
                    f.action,
                    FaultAction::Kill | FaultAction::Term | FaultAction::Stop
                ) =>
            {
                return Err(problem(
                    at("at_round"),
                    format!(
                        "at_round works with kill, term and stop (the world's signals), not with `{}`, which the agent carries out when it publishes a step",
                        f.action.name()
                    ),
                    "use at_step = N",
                ));
            }
            _ => {}
        }
        if let (Some(steps), Some(step)) = (steps, f.at_step)
            && step > steps
        {
            return Err(problem(
                at("at_step"),
                format!(
                    "at_step = {step} is beyond the run, which has {steps} steps (t_end = {} / dt = {})",
                    t.t_end, t.dt
                ),
                format!("use a step between 0 and {steps}"),
            ));
        }
        let rounds = steps.map(|n| n * crate::integrate::rounds_per_step(t.integrator));
        if let (Some(rounds), Some(round)) = (rounds, f.at_round)
            && round > rounds
        {
            return Err(problem(
                at("at_round"),
                format!("at_round = {round} is beyond the run, which has {rounds} rounds"),
                format!("use a round between 0 and {rounds}"),
            ));
        }
        match (f.action.needs_duration(), f.duration_ms) {
            (true, None) | (true, Some(0)) => {
                return Err(problem(
                    at("duration_ms"),
                    format!(
                        "action `{}` needs duration_ms > 0 (how long to {})",
                        f.action.name(),
                        if f.action == FaultAction::Stop {
                            "keep the process stopped"
                        } else {
                            "delay each publish"
                        }
                    ),
                    "add duration_ms = 500, for example (duration_ms=500 in a --fault flag)",
                ));
            }
            (false, Some(_)) => {
                return Err(problem(
                    at("duration_ms"),
                    format!(
                        "duration_ms applies to stop and delay only, not to `{}`",
                        f.action.name()
                    ),
                    "remove duration_ms",
                ));
            }
            _ => {}
        }
    }
    Ok(())
}

/// Draws uniform numbers in [0, 1) from 53 random bits: the same on every platform.
fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Draws attempts per individual before a box is declared too small.
const DRAWS_PER_INDIVIDUAL: usize = 10_000;

/// Draws in all, per individual, before a box is declared too crowded (on top of a fixed
/// allowance): random placement slows to a crawl near its jamming density, long before the
/// box is geometrically full, and a large swarm must fail in seconds rather than hours.
const DRAWS_PER_INDIVIDUAL_TOTAL: usize = 20;
const DRAWS_ALLOWANCE: usize = 1_000_000;

/// An upper bound on how many points with pairwise distance ≥ `sep` a box holds: the disks of
/// radius sep/2 around them are disjoint and lie inside the box grown by sep/2 on every side.
fn box_capacity(b: [[f64; 2]; 2], sep: f64) -> f64 {
    let (w, h) = (b[1][0] - b[0][0], b[1][1] - b[0][1]);
    (w + sep) * (h + sep) / (std::f64::consts::PI * sep * sep / 4.0)
}

/// Samples `count` points in the box, each at least `sep` from every earlier one (a point too
/// close is redrawn). Returns why it gave up when the box is too small or too crowded.
fn sample_box(
    seed: u64,
    swarm: usize,
    count: usize,
    b: [[f64; 2]; 2],
    sep: f64,
) -> Result<Vec<[f64; 2]>, String> {
    let capacity = box_capacity(b, sep);
    if count as f64 > capacity {
        return Err(format!(
            "at most {} points {sep} apart fit in it, even packed perfectly",
            capacity.floor()
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(swarm as u64);
    let mut pts: Vec<[f64; 2]> = Vec::with_capacity(count);
    let sep2 = sep * sep;
    // A grid of cells at least `sep` wide (a little more, against rounding): a point closer
    // than `sep` to a new point lies in one of the 3 × 3 cells around it, so this accepts
    // exactly the points that a test against every earlier point accepts, in O(1) instead of
    // O(count). Cells are widened so that the grid has O(count) of them.
    let (w, h) = (b[1][0] - b[0][0], b[1][1] - b[0][1]);
    let n = count as f64;
    let cell = (sep.max((w * h / n).sqrt()).max(w.max(h) / n)) * (1.0 + 1e-6);
    let nx = ((w / cell).floor() as usize).saturating_add(1);
    let ny = ((h / cell).floor() as usize).saturating_add(1);
    let cell_of = |x: f64, y: f64| {
        (
            (((x - b[0][0]) / cell).floor().max(0.0) as usize).min(nx - 1),
            (((y - b[0][1]) / cell).floor().max(0.0) as usize).min(ny - 1),
        )
    };
    const NONE: u32 = u32::MAX;
    // Singly linked lists of the points in each cell: head per cell, next per point.
    let mut head = vec![NONE; nx.saturating_mul(ny)];
    let mut next: Vec<u32> = Vec::with_capacity(count);
    let budget = count
        .saturating_mul(DRAWS_PER_INDIVIDUAL_TOTAL)
        .saturating_add(DRAWS_ALLOWANCE);
    let mut draws = 0usize;
    while pts.len() < count {
        let mut placed = false;
        for _ in 0..DRAWS_PER_INDIVIDUAL {
            if draws == budget {
                return Err(format!(
                    "random placement found room for only {} of the {count} individuals in {budget} draws",
                    pts.len()
                ));
            }
            draws += 1;
            let x = b[0][0] + unit(&mut rng) * w;
            let y = b[0][1] + unit(&mut rng) * h;
            let (cx, cy) = cell_of(x, y);
            let mut clear = true;
            'cells: for gy in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
                for gx in cx.saturating_sub(1)..=(cx + 1).min(nx - 1) {
                    let mut j = head[gy * nx + gx];
                    while j != NONE {
                        let p = pts[j as usize];
                        let (dx, dy) = (p[0] - x, p[1] - y);
                        if dx * dx + dy * dy < sep2 {
                            clear = false;
                            break 'cells;
                        }
                        j = next[j as usize];
                    }
                }
            }
            if clear {
                let c = cy * nx + cx;
                next.push(head[c]);
                head[c] = pts.len() as u32;
                pts.push([x, y]);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(format!(
                "after placing {} individuals, {DRAWS_PER_INDIVIDUAL} draws in a row found no free place for the next one",
                pts.len()
            ));
        }
    }
    Ok(pts)
}

fn resolve(mut s: Scenario) -> Result<Resolved, Problem> {
    use Seg::{Index, Key};
    let seed = s.seed;
    if s.monitor.snapshots.is_none() {
        s.monitor.snapshots = Some(default_snapshots(s.time.t_end));
    }
    let mut sampled = vec![false; s.swarm.len()];
    for (k, sw) in s.swarm.iter_mut().enumerate() {
        if let Some(b) = sw.start.bbox {
            let sep = sw.start.min_separation.unwrap_or(3.0 * sw.radius);
            let pts = sample_box(seed, k, sw.count, b, sep).map_err(|why| {
                problem(
                    vec![Key("swarm"), Index(k), Key("start"), Key("box")],
                    format!(
                        "the box [[{}, {}], [{}, {}]] is too small for count = {} individuals at min_separation = {sep}: {why}",
                        b[0][0], b[0][1], b[1][0], b[1][1], sw.count
                    ),
                    "enlarge the box, lower min_separation or lower count",
                )
            })?;
            sw.start = StartSpec {
                bbox: None,
                min_separation: None,
                positions: Some(pts),
            };
            sampled[k] = true;
        }
    }
    let model = model_of(&s);
    let start: Vec<SwarmPositions> = s
        .swarm
        .iter()
        .map(|sw| {
            let ps = sw.start.positions.as_deref().unwrap_or_default();
            SwarmPositions {
                xs: ps.iter().map(|p| p[0]).collect(),
                ys: ps.iter().map(|p| p[1]).collect(),
            }
        })
        .collect();
    if let Some(c) = model.contacts(&start).first() {
        return Err(contact_problem(&s, &start, &sampled, c));
    }
    Ok(Resolved {
        scenario: s,
        model,
        start,
    })
}

/// The message for a start configuration outside D: who overlaps whom, by how much, and the
/// field to change (an explicit position where there is one, else the sampled box).
fn contact_problem(
    s: &Scenario,
    start: &[SwarmPositions],
    sampled: &[bool],
    c: &crate::model::Contact,
) -> Problem {
    use Seg::{Index, Key};
    let who = |k: usize, i: usize| {
        let p = start[k].point(i);
        format!("{}[{i}] at ({}, {})", s.swarm[k].name, p.x, p.y)
    };
    let field = |k: usize, i: usize| {
        if sampled[k] {
            vec![Key("swarm"), Index(k), Key("start"), Key("box")]
        } else {
            vec![
                Key("swarm"),
                Index(k),
                Key("start"),
                Key("positions"),
                Index(i),
            ]
        }
    };
    let pa = start[c.swarm_a].point(c.id_a);
    let ra = s.swarm[c.swarm_a].radius;
    let (other, pb, contact, needed, path) = match c.set {
        "O" => {
            let ob = &s.obstacle[c.swarm_b];
            (
                format!(
                    "obstacle[{}] (centre ({}, {}), radius {})",
                    c.swarm_b, ob.center[0], ob.center[1], ob.radius
                ),
                nalgebra::Point2::new(ob.center[0], ob.center[1]),
                ra + ob.radius,
                "radius + obstacle radius",
                field(c.swarm_a, c.id_a),
            )
        }
        set => {
            let (contact, needed) = if set == "Q" {
                (2.0 * ra, "2 × radius")
            } else {
                (ra + s.swarm[c.swarm_b].radius, "the sum of the two radii")
            };
            // Point at the explicit position the user wrote, preferring the later one.
            let path = if sampled[c.swarm_b] && !sampled[c.swarm_a] {
                field(c.swarm_a, c.id_a)
            } else {
                field(c.swarm_b, c.id_b)
            };
            (
                format!("individual {}", who(c.swarm_b, c.id_b)),
                start[c.swarm_b].point(c.id_b),
                contact,
                needed,
                path,
            )
        }
    };
    let distance = (pa - pb).norm();
    let gap = distance - contact;
    let verb = if gap < 0.0 { "overlap" } else { "touch" };
    problem(
        path,
        format!(
            "the start configuration is outside the domain of L: individual {} and {other} {verb}: their centres are {} apart, but must be more than {} ({needed}) apart: a gap of {} between the disk edges ({} = {} ≤ 0)",
            who(c.swarm_a, c.id_a),
            nice(distance),
            nice(contact),
            nice(gap),
            c.set,
            nice(c.value),
        ),
        format!(
            "move them apart, so that their centres are more than {} apart (every disk must be clear of every other disk and obstacle)",
            nice(contact)
        ),
    )
}

fn model_of(s: &Scenario) -> Model {
    Model::new(
        s.swarm
            .iter()
            .map(|sw| SwarmParams {
                count: sw.count,
                radius: sw.radius,
                target: Vector2::new(sw.target.center[0], sw.target.center[1]),
                target_radius: sw.target.radius,
                gains: sw.gains.into(),
            })
            .collect(),
        s.obstacle
            .iter()
            .map(|o| Obstacle {
                center: Vector2::new(o.center[0], o.center[1]),
                radius: o.radius,
            })
            .collect(),
    )
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn render_problem(text: &str, source: &Source, p: &Problem) -> String {
    let field = path_text(&p.path);
    let mut msg = match p.flag {
        Some(flag) => format!(
            "error: command-line flag `{flag}` (field `{field}`): {}",
            p.what
        ),
        None => {
            let loc = locate(text, &p.path)
                .map(|r| {
                    let (l, c) = line_col(text, r.start);
                    format!(", line {l}, column {c}")
                })
                .unwrap_or_default();
            format!(
                "error: scenario {}{loc}, field `{field}`: {}",
                source.label(),
                p.what
            )
        }
    };
    if let Some(fix) = &p.fix {
        let _ = write!(msg, "\n  fix: {fix}");
    }
    msg
}

/// Replaces Rust type names in serde's messages with words a scenario author uses.
fn plain_types(raw: &str) -> String {
    let mut m = raw.to_string();
    for (rust, plain) in [
        ("expected usize", "expected a whole number ≥ 0"),
        ("expected u64", "expected a whole number ≥ 0"),
        ("expected u32", "expected a whole number ≥ 0"),
        ("expected f64", "expected a number"),
        ("expected a sequence", "expected an array"),
        ("expected a map", "expected a table"),
    ] {
        m = m.replace(rust, plain);
    }
    if let Some(at) = m.find("expected struct ") {
        let rest = &m[at + "expected struct ".len()..];
        let end = rest
            .find(|c: char| !c.is_alphanumeric() && c != '_')
            .unwrap_or(rest.len());
        m = format!("{}expected a table{}", &m[..at], &rest[end..]);
    }
    m
}

/// For a "duplicate key" error (the document does not parse, so there is no tree to walk):
/// the dotted path of the key at `span`, found from the table header above it, and a message.
fn duplicate_key(text: &str, span: &Range<usize>) -> Option<(String, String)> {
    let key = text.get(span.clone())?.trim();
    if key.is_empty() {
        return None;
    }
    let line_start = text[..span.start].rfind('\n').map_or(0, |i| i + 1);
    let header_of = |line: &str| -> Option<(bool, String)> {
        let line = line.split('#').next().unwrap_or("").trim();
        if let Some(inner) = line.strip_prefix("[[") {
            Some((true, inner.split("]]").next()?.trim().to_string()))
        } else {
            let inner = line.strip_prefix('[')?;
            Some((false, inner.split(']').next()?.trim().to_string()))
        }
    };
    let this_line = text[line_start..].lines().next().unwrap_or("");
    if let Some((_, name)) = header_of(this_line) {
        return Some((
            name.clone(),
            format!("the table `[{name}]` is defined twice"),
        ));
    }
    if !text[line_start..span.start].trim().is_empty() {
        // Inside an inline table or a dotted key: name the key only.
        return Some((key.to_string(), format!("the key `{key}` is given twice")));
    }
    let lines: Vec<&str> = text[..line_start].lines().collect();
    let header = lines
        .iter()
        .enumerate()
        .rev()
        .find_map(|(n, l)| header_of(l).map(|h| (n, h)));
    let path = match header {
        None => key.to_string(),
        Some((_, (false, name))) => format!("{name}.{key}"),
        Some((n, (true, name))) => {
            let index = lines[..n]
                .iter()
                .filter(|l| header_of(l).is_some_and(|(aot, h)| aot && h == name))
                .count();
            format!("{name}[{index}].{key}")
        }
    };
    Some((path, format!("the key `{key}` is given twice")))
}

fn render_toml_error(text: &str, source: &Source, e: &toml::de::Error) -> String {
    let span = e.span().filter(|r| !(r.is_empty() && r.start == 0));
    let loc = span
        .as_ref()
        .map(|r| {
            let (l, c) = line_col(text, r.start);
            format!(", line {l}, column {c}")
        })
        .unwrap_or_default();
    let raw = e.message().trim();
    let missing = raw
        .strip_prefix("missing field ")
        .map(|rest| rest.trim_matches('`').to_string());
    let (field, message, fix): (Option<String>, String, Option<String>) = match missing {
        Some(name) => {
            // The span is the table that lacks the field (nothing for the top level).
            let parent = span
                .as_ref()
                .and_then(|r| path_of_table(text, r))
                .unwrap_or_default();
            let full = if parent.is_empty() {
                name.clone()
            } else {
                format!("{parent}.{name}")
            };
            if parent.is_empty() && name == "swarm" {
                (
                    Some(full),
                    "there is no [[swarm]] table: a scenario needs at least one swarm".into(),
                    Some(
                        "add a [[swarm]] table with name, count, target and start; `lbcs-world scenario` prints a complete example"
                            .into(),
                    ),
                )
            } else {
                let table = if parent.is_empty() {
                    "the top level".to_string()
                } else {
                    format!("`{parent}`")
                };
                (
                    Some(full),
                    format!("required field `{name}` is missing from {table}"),
                    Some("add the field; `lbcs-world scenario` shows a complete example".into()),
                )
            }
        }
        None if raw == "duplicate key"
            && span.as_ref().and_then(|r| duplicate_key(text, r)).is_some() =>
        {
            let (field, message) = span
                .as_ref()
                .and_then(|r| duplicate_key(text, r))
                .unwrap_or_default();
            (
                Some(field),
                message,
                Some("keep one of them: TOML allows each key once per table".into()),
            )
        }
        None => {
            let field = span
                .as_ref()
                .and_then(|r| path_at(text, r.start))
                .filter(|p| !p.is_empty());
            let fix = if raw.starts_with("unknown field") {
                Some("check the spelling; `lbcs-world scenario` prints every key with its meaning")
            } else if raw.starts_with("invalid type") || raw.starts_with("invalid value") {
                Some("see `lbcs-world scenario` for the expected type of this key")
            } else if raw.starts_with("invalid length") {
                Some("write the array with the number of elements given above")
            } else if raw.starts_with("unknown variant") {
                Some("use one of the values listed above")
            } else if field.is_none() {
                Some("fix the TOML syntax at that position")
            } else {
                None
            };
            (field, plain_types(raw), fix.map(String::from))
        }
    };
    let mut msg = match field {
        Some(f) => format!(
            "error: scenario {}{loc}, field `{f}`: {message}",
            source.label()
        ),
        None => format!("error: scenario {}{loc}: {message}", source.label()),
    };
    if let Some(fix) = fix {
        let _ = write!(msg, "\n  fix: {fix}");
    }
    msg
}

/// The span of the value at `path`, or of its deepest ancestor that the document has (the
/// `[[fault]]` header for a missing `fault[0].duration_ms`); `None` if not even the first
/// key is in the document.
fn locate(text: &str, path: &[Seg]) -> Option<Range<usize>> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    let mut span = None;
    let mut table: Option<&DeTable> = Some(root.get_ref());
    let mut array: Option<&toml::de::DeArray> = None;
    for seg in path {
        let value = match (seg, table, array) {
            (Seg::Key(k), Some(t), _) => t.get(*k),
            (Seg::Index(i), _, Some(a)) => a.get(*i),
            _ => None,
        };
        let Some(value) = value else {
            return span;
        };
        span = Some(value.span());
        table = None;
        array = None;
        match value.get_ref() {
            DeValue::Table(t) => table = Some(t),
            DeValue::Array(a) => array = Some(a),
            _ => {}
        }
    }
    span
}

/// A visitor of [`walk_document`]: path, key span, value span.
type Visit<'a> = dyn FnMut(&str, Option<Range<usize>>, Range<usize>) + 'a;

/// Visits every key and array element of the document with its path, key span (none for an
/// array element) and value span. A `[table]`'s value span covers only its header, so the walk
/// goes into every table and array, whatever their spans.
fn walk_document(text: &str, visit: &mut Visit<'_>) -> Option<()> {
    use toml::de::{DeTable, DeValue};
    fn walk(v: &DeValue, path: &mut String, visit: &mut Visit<'_>) {
        let len = path.len();
        match v {
            DeValue::Table(t) => {
                for (k, val) in t.iter() {
                    if !path.is_empty() {
                        path.push('.');
                    }
                    path.push_str(k.get_ref());
                    visit(path, Some(k.span()), val.span());
                    walk(val.get_ref(), path, visit);
                    path.truncate(len);
                }
            }
            DeValue::Array(a) => {
                for (i, val) in a.iter().enumerate() {
                    let _ = write!(path, "[{i}]");
                    visit(path, None, val.span());
                    walk(val.get_ref(), path, visit);
                    path.truncate(len);
                }
            }
            _ => {}
        }
    }
    let root = DeTable::parse(text).ok()?;
    let mut path = String::new();
    walk(&DeValue::Table(root.into_inner()), &mut path, visit);
    Some(())
}

/// The path of the deepest key or value that contains `offset`.
fn path_at(text: &str, offset: usize) -> Option<String> {
    let mut best: Option<(usize, String)> = None;
    walk_document(text, &mut |path, key, value| {
        let hit = key.is_some_and(|k| k.contains(&offset)) || value.contains(&offset);
        let depth = path.matches(['.', '[']).count();
        if hit && best.as_ref().is_none_or(|(d, _)| depth >= *d) {
            best = Some((depth, path.to_string()));
        }
    })?;
    best.map(|(_, p)| p)
}

/// The path of the deepest table whose span is exactly `span`; "" (the top level) if none.
fn path_of_table(text: &str, span: &Range<usize>) -> Option<String> {
    let mut best: Option<(usize, String)> = None;
    walk_document(text, &mut |path, _, value| {
        let depth = path.matches(['.', '[']).count();
        if value == *span && best.as_ref().is_none_or(|(d, _)| depth >= *d) {
            best = Some((depth, path.to_string()));
        }
    })?;
    Some(best.map(|(_, p)| p).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_paper_scenario_resolves() {
        let r = parse(PAPER_TOML, Source::Embedded, &Overrides::default()).expect("paper");
        assert_eq!(r.start.len(), 2);
        assert_eq!(r.start[0].len(), 8);
        assert_eq!(r.fixed_steps(), 16000);
        for p in r.start[0].points() {
            assert!((0.0..=15.0).contains(&p.x) && (0.0..=15.0).contains(&p.y));
        }
        for p in r.start[1].points() {
            assert!((45.0..=60.0).contains(&p.x) && (0.0..=15.0).contains(&p.y));
        }
    }

    #[test]
    fn resolved_scenario_round_trips_exactly() {
        let r = parse(PAPER_TOML, Source::Embedded, &Overrides::default()).expect("paper");
        let again = parse(&r.to_toml(), Source::Embedded, &Overrides::default()).expect("again");
        assert_eq!(r, again);
    }

    #[test]
    fn sampling_is_pinned() {
        // Fixed expectations: a change of RNG or of the draw order breaks every saved run.
        let pts = sample_box(1, 0, 3, [[0.0, 0.0], [15.0, 15.0]], 3.0).expect("sample");
        assert_eq!(pts[0], [6.037284954972721, 1.2057556339467297]);
        assert_eq!(pts[2], [4.255358869556065, 10.659153355216631]);
        let blue = sample_box(1, 1, 1, [[45.0, 0.0], [60.0, 15.0]], 3.0).expect("sample");
        assert_eq!(blue[0], [57.778682412662775, 0.7637004900304217]);
        let other = sample_box(1, 1, 3, [[0.0, 0.0], [15.0, 15.0]], 3.0).expect("sample");
        assert_ne!(pts, other, "each swarm draws from its own stream");
    }

    #[test]
    fn line_and_column_are_one_based() {
        assert_eq!(line_col("a\nbc\n", 3), (2, 2));
    }
}
