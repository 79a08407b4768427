//! The faults of a run (DESIGN §7): what a `[[fault]]` entry says, the one grammar of the
//! `--fault` flag (the user's, and the hidden one the world hands an agent for the faults it
//! carries out itself), and the process a fault is aimed at. When a fault happens is the
//! world's business (`lbcs-world`'s fault plan); random faults are drawn by the scenario
//! (`scenario::chaos`), from the scenario's seed.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultAction {
    Kill,
    Term,
    Stop,
    Delay,
    Drop,
    Nan,
    /// The agent publishes its true positions under a header that claims a wrong T and a
    /// wrong smallest Q for them: what the monitor must not believe.
    Lie,
    /// The agent flips the lowest bit of one published x (its own state stays as it was): a
    /// sample damaged on its way.
    Corrupt,
    Panic,
}

impl FaultAction {
    pub const ALL: [(&'static str, FaultAction); 9] = [
        ("kill", FaultAction::Kill),
        ("term", FaultAction::Term),
        ("stop", FaultAction::Stop),
        ("delay", FaultAction::Delay),
        ("drop", FaultAction::Drop),
        ("nan", FaultAction::Nan),
        ("lie", FaultAction::Lie),
        ("corrupt", FaultAction::Corrupt),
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

    /// `stop` and `delay` last `duration_ms`; the others are instantaneous.
    pub fn needs_duration(self) -> bool {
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

impl FaultSpec {
    /// Parses `--fault "kill agent:red at_step=500 [duration_ms=300]"` (or `at_round=R`).
    pub fn parse(text: &str) -> Result<FaultSpec, String> {
        let mut words = text.split_whitespace();
        let action_word = words.next().ok_or("it is empty")?;
        let action = FaultAction::parse(action_word).ok_or_else(|| {
            format!(
                "unknown action `{action_word}` (expected kill, term, stop, delay, drop, nan, lie, corrupt or panic)"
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

    /// The fault as a `--fault` flag value, in the grammar [`FaultSpec::parse`] reads back.
    pub fn to_flag(&self) -> String {
        let mut flag = format!("{} {}", self.action.name(), self.target);
        for (key, value) in [
            ("at_step", self.at_step),
            ("at_round", self.at_round),
            ("duration_ms", self.duration_ms),
        ] {
            if let Some(v) = value {
                flag.push_str(&format!(" {key}={v}"));
            }
        }
        flag
    }
}

/// A fault an agent carries out itself on the state it publishes at `step` (delay, drop, nan,
/// lie, corrupt, panic), as the world passes it on the agent's hidden `--fault` flag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentFault {
    pub action: FaultAction,
    pub step: u64,
    pub duration_ms: u64,
}

impl AgentFault {
    /// The agent's `--fault` value for `spec` (an agent's fault: checked with the scenario to
    /// have `at_step`).
    pub fn flag(spec: &FaultSpec) -> String {
        spec.to_flag()
    }

    /// What an agent carries out of `spec` (its target aside): of [`AgentFault::flag`]
    /// read back with [`FaultSpec::parse`], what the world asked of it.
    pub fn of(spec: &FaultSpec) -> Result<AgentFault, String> {
        Ok(AgentFault {
            action: spec.action,
            step: spec.at_step.ok_or("an agent's fault needs at_step")?,
            duration_ms: spec.duration_ms.unwrap_or(0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flag_reads_back_as_written() {
        for text in [
            "kill agent:red at_step=500",
            "stop monitor at_round=12 duration_ms=300",
            "delay agent:1 at_step=7 duration_ms=50",
        ] {
            let spec = FaultSpec::parse(text).expect("valid");
            assert_eq!(spec.to_flag(), text);
            assert_eq!(FaultSpec::parse(&spec.to_flag()).expect("again"), spec);
        }
        let flag = AgentFault::flag(
            &FaultSpec::parse("delay agent:red at_step=9 duration_ms=40").expect("valid"),
        );
        let f = AgentFault::of(&FaultSpec::parse(&flag).expect("read back")).expect("agent flag");
        assert_eq!(
            f,
            AgentFault {
                action: FaultAction::Delay,
                step: 9,
                duration_ms: 40
            }
        );
    }
}
