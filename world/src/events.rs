//! The world's own events (faults, losses, restarts, stalls), one `events.jsonl` line each,
//! appended after the monitor's once every child has exited.

use std::path::Path;
use std::time::Instant;

use lbcs::error::{Failure, io_failure};
use serde::Serialize;

/// One event of the world; `kind` names it in `events.jsonl`. The fields keep the order the
/// lines have always had.
#[derive(Debug, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum WorldEvent {
    /// A fault carried out, by the world (a signal) or by the agent itself.
    Fault {
        action: &'static str,
        target: String,
        at_step: Option<u64>,
        at_round: Option<u64>,
        step: u64,
        round: u64,
        pid: u32,
        duration_ms: Option<u64>,
        by: &'static str,
    },
    /// A stopped process got SIGCONT.
    FaultEnd {
        action: &'static str,
        process: String,
        pid: u32,
    },
    ProcessLost {
        process: String,
        pid: u32,
        step: u64,
        status: String,
        killed_by_world: bool,
    },
    /// A restarted process, or (`remote`) a successor on another host that took over.
    Restart {
        process: String,
        old_pid: Option<u32>,
        pid: u32,
        step: u64,
        restart: u32,
        resume_round: Option<u64>,
        restart_ms: f64,
        #[serde(skip_serializing_if = "is_false")]
        remote: bool,
    },
    /// The process that held a stalled run up.
    Stall {
        process: String,
        pid: Option<u32>,
        step: u64,
        message: String,
        #[serde(skip_serializing_if = "is_false")]
        remote: bool,
    },
    /// An agent on another host, taken for stalled, published again by itself.
    StallEnded {
        process: String,
        pid: u32,
        step: u64,
        round: u64,
        remote: bool,
    },
}

fn is_false(b: &bool) -> bool {
    !b
}

/// An event with its time: milliseconds since the world started.
#[derive(Debug, Serialize)]
pub struct Stamped {
    wall_ms: f64,
    #[serde(flatten)]
    event: WorldEvent,
}

/// The world's events of one run, stamped against the run's start.
#[derive(Debug)]
pub struct EventLog {
    started: Instant,
    events: Vec<Stamped>,
}

impl EventLog {
    /// The log of a world that starts now.
    pub fn start() -> Self {
        EventLog {
            started: Instant::now(),
            events: Vec::new(),
        }
    }

    pub fn push(&mut self, event: WorldEvent) {
        let wall_ms = (self.started.elapsed().as_secs_f64() * 1e3).round();
        self.events.push(Stamped { wall_ms, event });
    }

    /// Appends the events to `path`, one JSON line each.
    pub fn append_to(&self, path: &Path) -> Result<(), Failure> {
        use std::io::Write;
        if self.events.is_empty() {
            return Ok(());
        }
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| io_failure("open", path, e))?;
        for ev in &self.events {
            let line = serde_json::to_string(ev).expect("an event serialises");
            writeln!(f, "{line}").map_err(|e| io_failure("write", path, e))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn line(event: WorldEvent) -> String {
        serde_json::to_string(&Stamped {
            wall_ms: 12.0,
            event,
        })
        .unwrap()
    }

    #[test]
    fn lines_are_those_of_the_hand_written_json() {
        let restart = WorldEvent::Restart {
            process: "agent `red`".into(),
            old_pid: Some(7),
            pid: 8,
            step: 3,
            restart: 1,
            resume_round: None,
            restart_ms: 1.5,
            remote: false,
        };
        assert_eq!(
            line(restart),
            json!({"wall_ms": 12.0, "kind": "restart", "process": "agent `red`", "old_pid": 7,
                "pid": 8, "step": 3, "restart": 1, "resume_round": null, "restart_ms": 1.5})
            .to_string()
        );
        let stall = WorldEvent::Stall {
            process: "the monitor".into(),
            pid: None,
            step: 3,
            message: "m".into(),
            remote: true,
        };
        assert_eq!(
            line(stall),
            json!({"wall_ms": 12.0, "kind": "stall", "process": "the monitor", "pid": null,
                "step": 3, "message": "m", "remote": true})
            .to_string()
        );
        let fault = WorldEvent::Fault {
            action: "kill",
            target: "agent:red".into(),
            at_step: Some(5),
            at_round: None,
            step: 5,
            round: 20,
            pid: 9,
            duration_ms: None,
            by: "world",
        };
        assert_eq!(
            line(fault),
            json!({"wall_ms": 12.0, "kind": "fault", "action": "kill", "target": "agent:red",
                "at_step": 5, "at_round": null, "step": 5, "round": 20, "pid": 9,
                "duration_ms": null, "by": "world"})
            .to_string()
        );
        let end = WorldEvent::FaultEnd {
            action: "stop",
            process: "the monitor".into(),
            pid: 4,
        };
        assert_eq!(
            line(end),
            json!({"wall_ms": 12.0, "kind": "fault_end", "action": "stop",
                "process": "the monitor", "pid": 4})
            .to_string()
        );
    }
}
