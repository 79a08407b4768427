//! The scenario file's schema (DESIGN §3): its tables with their defaults, as serde reads and
//! writes them.

use serde::{Deserialize, Serialize};

use crate::fault::{FaultSpec, FaultTarget};
use crate::integrate::Integrator;
use crate::model::Gains;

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
    /// Impairments of the links between agents (delay, jitter, loss), see [`LinkSpec`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub link: Vec<LinkSpec>,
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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeSpec {
    pub t_end: f64,
    pub dt: f64,
    pub integrator: Integrator,
    pub rtol: f64,
    pub atol: f64,
    /// How an agent's steps depend on its peers' (see [`Coupling`]).
    pub coupling: Coupling,
    /// Simulated seconds per wall second the agents keep to (1 = real time); 0 runs as fast
    /// as the machine allows.
    pub rate: f64,
}

impl Default for TimeSpec {
    fn default() -> Self {
        TimeSpec {
            t_end: 800.0,
            dt: 0.05,
            integrator: Integrator::Rk4,
            rtol: 1e-9,
            atol: 1e-9,
            coupling: Coupling::Lockstep,
            rate: 0.0,
        }
    }
}

/// How an agent's steps depend on its peers' states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Coupling {
    /// Every round waits for every peer's state of the same round: the answer is the
    /// reference's, whatever the timing.
    Lockstep,
    /// Each agent steps at its own pace with the newest state of each peer it has received,
    /// held over all stages of the step; what it used is recorded (`inputs.csv`) for replay.
    Latest,
}

impl Coupling {
    pub fn name(self) -> &'static str {
        match self {
            Coupling::Lockstep => "lockstep",
            Coupling::Latest => "latest",
        }
    }
}

/// `[[link]]`: what the link from one swarm's agent to another's does to the states it
/// carries. `"*"` matches any swarm; where several tables match a link, the most specific
/// wins (both names, then `from` alone, then `to` alone, then neither), and among equally
/// specific ones the last in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSpec {
    #[serde(default = "any_swarm")]
    pub from: String,
    #[serde(default = "any_swarm")]
    pub to: String,
    /// Wall time between a state's publication and its arrival at the receiver.
    #[serde(default)]
    pub delay_ms: f64,
    /// Up to this much more delay, drawn per state from the scenario's seed.
    #[serde(default)]
    pub jitter_ms: f64,
    /// Probability that a state never arrives, drawn per state from the scenario's seed.
    #[serde(default)]
    pub loss: f64,
}

/// The `from`/`to` of a link table that matches every swarm.
pub const ANY_SWARM: &str = "*";

fn any_swarm() -> String {
    ANY_SWARM.into()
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
    /// Also write `run.mcap` (the run for Foxglove, `lbcs-monitor export`) at the end.
    pub mcap: bool,
    /// The monitor re-evaluates L (and every velocity) from the positions itself every this
    /// many steps, and at the last step; resolved to [`default_verify_every`] when left out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verify_every: Option<u64>,
}

/// What one round of an agent costs besides its pairs (the exchange, the wake-ups, the
/// stepper), in pair evaluations: about 20 µs, at about 1 ns a pair.
const ROUND_OVERHEAD_PAIRS: f64 = 20_000.0;

/// The monitor's share of an agent's work that its re-evaluations of L may take.
const VERIFY_SHARE: f64 = 0.1;

/// The stride at which the monitor's full re-evaluation (all N² pairs, once per step) costs
/// at most [`VERIFY_SHARE`] of what an agent does in a step: `evaluations` rounds of its
/// n_k·N pairs (N²/K on average) and their overhead.
pub fn default_verify_every(counts: &[usize], evaluations_per_step: u64) -> u64 {
    let n: f64 = counts.iter().map(|&c| c as f64).sum();
    let k = counts.len().max(1) as f64;
    let agent = evaluations_per_step as f64 * (n * n / k + ROUND_OVERHEAD_PAIRS);
    let stride = (n * n / (VERIFY_SHARE * agent)).ceil();
    if stride.is_finite() && stride >= 1.0 {
        stride as u64
    } else {
        1
    }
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
            mcap: false,
            verify_every: None,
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

/// Number of fixed steps (euler, rk4) of the run `t`.
pub(super) fn fixed_steps(t: &TimeSpec) -> u64 {
    (t.t_end / t.dt).round().max(1.0) as u64
}

pub(super) fn swarm_index(swarms: &[SwarmSpec], name_or_index: &str) -> Option<usize> {
    if let Some(k) = swarms.iter().position(|s| s.name == name_or_index) {
        return Some(k);
    }
    name_or_index
        .parse::<usize>()
        .ok()
        .filter(|&k| k < swarms.len())
}

pub(super) fn fault_target(swarms: &[SwarmSpec], target: &str) -> Option<FaultTarget> {
    match target {
        "monitor" => Some(FaultTarget::Monitor),
        "world" => Some(FaultTarget::World),
        _ => target
            .strip_prefix("agent:")
            .and_then(|s| swarm_index(swarms, s))
            .map(FaultTarget::Agent),
    }
}
