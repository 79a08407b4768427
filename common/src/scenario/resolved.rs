//! The resolved scenario: every default filled in, start positions sampled and checked to be
//! inside the domain of L.

use nalgebra::Vector2;

use super::diagnostics::{Problem, Seg, nice, problem};
use super::schema::{
    Scenario, StartSpec, default_snapshots, default_verify_every, fault_target, fixed_steps,
    swarm_index,
};
use super::starts::sample_box;
use crate::fault::{FaultSpec, FaultTarget};
use crate::model::{Model, Obstacle, SwarmParams, SwarmPositions};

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

pub(super) fn resolve(mut s: Scenario) -> Result<Resolved, Problem> {
    use Seg::{Index, Key};
    let seed = s.seed;
    if s.monitor.snapshots.is_none() {
        s.monitor.snapshots = Some(default_snapshots(s.time.t_end));
    }
    if s.monitor.verify_every.is_none() && s.time.coupling == super::schema::Coupling::Latest {
        // Agents of a `latest` run compute with held peers, so their S_k are not the joint
        // state's: the monitor evaluates every step itself.
        s.monitor.verify_every = Some(1);
    }
    if s.monitor.verify_every.is_none() {
        let counts: Vec<usize> = s.swarm.iter().map(|sw| sw.count).collect();
        let evaluations = crate::integrate::rounds_per_step(s.time.integrator);
        s.monitor.verify_every = Some(default_verify_every(&counts, evaluations));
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
    let who = |k: usize, i: usize| {
        let p = start[k].point(i);
        format!("{}[{i}] at ({}, {})", s.swarm[k].name, p.x, p.y)
    };
    let field = |k: usize, i: usize| start_field(sampled[k], k, i);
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

/// The field that placed individual `i` of swarm `k`: its box if it was sampled, else its
/// explicit position.
fn start_field(sampled: bool, k: usize, i: usize) -> Vec<Seg> {
    use Seg::{Index, Key};
    if sampled {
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
