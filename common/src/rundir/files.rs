//! The files of a run directory (DESIGN §8), named in one place: the crates that write or read
//! them use these names, and the CSV logs' headers next to them.

/// The resolved scenario: passed back in, it repeats the run exactly.
pub const SCENARIO_TOML: &str = "scenario.toml";
/// Who ran what, where and when ([`super::Meta`]).
pub const META_JSON: &str = "meta.json";
/// How the run ended ([`super::Summary`]).
pub const SUMMARY_JSON: &str = "summary.json";
/// One JSON object a line: violations, faults, restarts, hand-overs.
pub const EVENTS_JSONL: &str = "events.jsonl";
/// Per step: L, the collision-set minima and the largest speed.
pub const LYAPUNOV_CSV: &str = "lyapunov.csv";
/// Per step and swarm: centroid, distance to the target, T.
pub const SWARMS_CSV: &str = "swarms.csv";
/// Every `trajectory_every` steps: each individual's position and velocity.
pub const TRAJECTORY_CSV: &str = "trajectory.csv";
/// Per step: the closest approach between disk edges, by set.
pub const CLEARANCE_CSV: &str = "clearance.csv";
/// Per step, agent and peer: the peer state the step was computed with, and its age.
pub const INPUTS_CSV: &str = "inputs.csv";
/// dopri5 runs only: one row per trial step.
pub const TRIALS_CSV: &str = "trials.csv";

pub const LYAPUNOV_HEADER: [&str; 7] = ["step", "t", "L", "min_q", "min_w", "min_o", "max_speed"];
pub const SWARMS_HEADER: [&str; 7] = ["step", "t", "swarm", "cx", "cy", "target_distance", "T"];
pub const TRAJECTORY_HEADER: [&str; 8] = ["step", "t", "swarm", "id", "x", "y", "vx", "vy"];
pub const CLEARANCE_HEADER: [&str; 5] = ["step", "t", "within_swarm", "between_swarms", "obstacle"];
pub const INPUTS_HEADER: [&str; 6] = ["step", "t", "swarm", "peer", "peer_step", "age_ms"];
/// dopri5 runs only: one row per trial step, accepted or rejected.
pub const TRIALS_HEADER: [&str; 6] = ["trial", "t", "dt", "error", "accepted", "step"];
