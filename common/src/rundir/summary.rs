//! `summary.json`: how a run ended and what its logs found.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::scenario::Resolved;

/// How a run ended, as `summary.json` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Finished, no violation, every swarm arrived.
    Ok,
    /// Finished (or aborted on a violation) with a violation or a swarm that did not arrive.
    Failed,
    /// Lost a process or hit a timeout that supervision could not recover.
    Faulted,
    /// Stopped by Ctrl-C or SIGTERM.
    Interrupted,
}

impl Verdict {
    pub fn exit_code(self) -> i32 {
        use crate::error::exit;
        match self {
            Verdict::Ok => exit::OK,
            Verdict::Failed => exit::VERDICT_FAILED,
            Verdict::Faulted => exit::RUNTIME_FAULT,
            Verdict::Interrupted => exit::INTERRUPTED,
        }
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub verdict: Verdict,
    /// Why the verdict is not ok (empty when it is).
    pub reason: String,
    /// "reference" or "run".
    pub mode: String,
    pub integrator: String,
    pub dt: f64,
    /// Last step logged.
    pub steps: u64,
    /// Simulated time of the last step logged.
    pub t_end: f64,
    #[serde(rename = "L_initial", with = "nan_as_null")]
    pub l_initial: f64,
    #[serde(rename = "L_final", with = "nan_as_null")]
    pub l_final: f64,
    /// Largest (L_s − L_{s−1}) / |L_{s−1}| over the run; ≤ 0 means L never increased.
    #[serde(rename = "max_relative_L_increase", with = "nan_as_null")]
    pub max_relative_l_increase: f64,
    /// Collision-set minima over every logged step (null when the set is empty).
    pub min_q: Option<f64>,
    pub min_w: Option<f64>,
    pub min_o: Option<f64>,
    /// Distance of each centroid from its target at the last step, by swarm name.
    pub final_centroid_distance: serde_json::Map<String, Value>,
    /// Whether each centroid ended inside its target disk, by swarm name.
    pub arrived: serde_json::Map<String, Value>,
    /// Time of the first logged step with each centroid inside its target disk (null: never).
    pub arrival_t: serde_json::Map<String, Value>,
    /// The closest approach between disk edges over the run, as a length (negative: overlap),
    /// within a swarm, between swarms and to an obstacle, each with when it happened (null
    /// when the set is empty).
    pub clearance: Clearances,
    pub violations: u64,
    pub rounds: u64,
    pub wall_s: f64,
    pub rounds_per_s: f64,
    pub accepted_steps: u64,
    pub rejected_steps: u64,
    pub restarts: u64,
    pub faults: u64,
    /// `run` only: the CPU time the monitor spent (user + system) up to its summary: what
    /// the run's judge cost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub monitor_cpu_s: Option<f64>,
    /// Steps the agents finished after they were due (`time.rate` > 0; a run only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deadline_misses: Option<u64>,
    /// Wall time from the world's go to the monitor's log of the last step (a run only):
    /// a paced run's (`time.rate`) measure against t_end / rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_from_go_s: Option<f64>,
}

/// JSON has no NaN or infinity: such a value is written as `null` and read back as NaN, so
/// the summary of a run that went non-finite still reads back.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// [`Summary::clearance`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Clearances {
    pub within_swarm: Option<Closest>,
    pub between_swarms: Option<Closest>,
    pub obstacle: Option<Closest>,
}

/// A smallest gap and the first logged step where it occurred.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Closest {
    pub gap: f64,
    pub step: u64,
    pub t: f64,
}

impl Closest {
    /// Keeps the smaller gap; a NaN gap is reported as non-finite elsewhere, not here.
    pub(super) fn update(slot: &mut Option<Closest>, gap: f64, step: u64, t: f64) {
        if gap.is_finite() && slot.is_none_or(|c| gap < c.gap) {
            *slot = Some(Closest { gap, step, t });
        }
    }
}

impl Summary {
    /// A summary for a run whose monitor left none (it was lost): what the world knows.
    pub fn without_logs(
        mode: &str,
        r: &Resolved,
        verdict: Verdict,
        reason: &str,
        wall_s: f64,
    ) -> Self {
        let names = r.scenario.swarm.iter().map(|s| s.name.clone());
        Summary {
            verdict,
            reason: reason.to_string(),
            mode: mode.to_string(),
            integrator: r.scenario.time.integrator.name().to_string(),
            dt: r.scenario.time.dt,
            steps: 0,
            t_end: 0.0,
            l_initial: f64::NAN,
            l_final: f64::NAN,
            max_relative_l_increase: f64::NAN,
            min_q: None,
            min_w: None,
            min_o: None,
            final_centroid_distance: names.clone().map(|n| (n, Value::Null)).collect(),
            arrived: names.clone().map(|n| (n, json!(false))).collect(),
            arrival_t: names.map(|n| (n, Value::Null)).collect(),
            clearance: Clearances::default(),
            violations: 0,
            rounds: 0,
            wall_s,
            rounds_per_s: 0.0,
            accepted_steps: 0,
            rejected_steps: 0,
            restarts: 0,
            faults: 0,
            monitor_cpu_s: None,
            deadline_misses: None,
            wall_from_go_s: None,
        }
    }
}

/// How the driver (reference or monitor) saw the run end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Finished,
    /// Stopped early because `on_violation = "abort"` fired.
    Aborted,
    Faulted,
    Interrupted,
}

/// What the driver knows at the end that the logs do not.
#[derive(Debug, Clone)]
pub struct RunEnd {
    pub outcome: Outcome,
    pub reason: String,
    pub mode: String,
    pub integrator: String,
    pub dt: f64,
    pub rounds: u64,
    pub wall_s: f64,
    pub accepted_steps: u64,
    pub rejected_steps: u64,
    pub restarts: u64,
    pub faults: u64,
}
