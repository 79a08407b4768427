//! The scenario file of DESIGN §3, from TOML text to the [`Resolved`] scenario that reproduces a
//! run exactly. Each concern has its own module:
//! - `schema`: the tables and their defaults ([`Scenario`] and its parts), as serde reads them;
//! - `overrides`: the command-line values that replace the file's ([`Overrides`]);
//! - `chaos`: the random faults of `--chaos`, drawn from the scenario's seed;
//! - `validate`: one named check per section, each with a message and a fix;
//! - `starts`: seeded sampling of start positions in a box;
//! - `resolved`: defaults filled in, starts sampled and checked against the domain of L;
//! - `diagnostics`: messages that name the file, the field and its line:column (DESIGN §4).
//!
//! The fault syntax itself lives in [`crate::fault`]. Child modules use each other (the schema,
//! the diagnostics), never this one: this module only puts them together.

mod chaos;
mod diagnostics;
mod overrides;
mod resolved;
mod schema;
mod starts;
mod validate;

use std::path::Path;

pub use chaos::{MAX_CHAOS, chaos_faults};
pub use diagnostics::{Seg, Source};
pub use overrides::Overrides;
pub use resolved::Resolved;
pub use schema::{
    ANY_SWARM, Coupling, GainsSpec, LinkSpec, LockstepSpec, MAX_SNAPSHOTS, MAX_WINDOW, MonitorSpec,
    ObstacleSpec, OnViolation, RestartPolicy, Scenario, StartSpec, SupervisionSpec, SwarmSpec,
    TargetSpec, TimeSpec, default_snapshots,
};

use crate::error::Failure;
use diagnostics::{Problem, line_col, render_problem, render_toml_error};
use overrides::{FromFlag, apply_overrides};
use resolved::resolve;
use validate::validate;

/// The embedded paper scenario (DESIGN §2), with comments; `lbcs-world scenario` prints it.
pub const PAPER_TOML: &str = include_str!("paper.toml");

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
    let mut from_flag = FromFlag::new();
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
    fn the_default_verify_stride_keeps_the_monitor_within_a_tenth_of_an_agent() {
        use super::schema::default_verify_every;
        // The paper: 16 individuals, rk4: a full check every step is nothing next to a round.
        let r = parse(PAPER_TOML, Source::Embedded, &Overrides::default()).expect("paper");
        assert_eq!(r.scenario.monitor.verify_every, Some(1));
        assert_eq!(default_verify_every(&[128, 128], 4), 4);
        // 2 × 2,048 with rk4: N² = 16.8 M pairs against 4 × 8.4 M a step for one agent.
        assert_eq!(default_verify_every(&[2048, 2048], 4), 5);
        assert_eq!(default_verify_every(&[2048, 2048], 1), 20);
        // Many small swarms: each agent's share is small, so the stride grows with K.
        assert!(default_verify_every(&[8; 64], 1) > default_verify_every(&[8; 2], 1));
        let set = PAPER_TOML.replace("[monitor]\n", "[monitor]\nverify_every = 9\n");
        let r = parse(&set, Source::Embedded, &Overrides::default()).expect("set");
        assert_eq!(
            r.scenario.monitor.verify_every,
            Some(9),
            "a given stride is kept"
        );
    }

    #[test]
    fn resolved_scenario_round_trips_exactly() {
        let r = parse(PAPER_TOML, Source::Embedded, &Overrides::default()).expect("paper");
        let again = parse(&r.to_toml(), Source::Embedded, &Overrides::default()).expect("again");
        assert_eq!(r, again);
    }

    #[test]
    fn more_swarms_than_a_run_has_room_for_are_refused() {
        let swarms = |k: usize| -> String {
            (0..k)
                .map(|i| {
                    format!(
                        "[[swarm]]\nname = \"s{i}\"\ncount = 1\ntarget = {{ center = [0.0, 0.0], radius = 0.5 }}\n\
                         start = {{ box = [[{x}.0, 10.0], [{x}.5, 10.5]] }}\n",
                        x = 3 * i
                    )
                })
                .collect()
        };
        let resolved = |k: usize| parse(&swarms(k), Source::Embedded, &Overrides::default());
        assert!(resolved(validate::MAX_SWARMS).is_ok());
        let refused = resolved(validate::MAX_SWARMS + 1).expect_err("one swarm too many");
        assert_eq!(refused.code, crate::error::exit::BAD_INPUT);
        assert!(
            refused.message.contains("254 swarms") && refused.message.contains("at most 253"),
            "{}",
            refused.message
        );
    }
}
