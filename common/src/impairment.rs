//! What a link between two agents does to the states it carries (`[[link]]`: delay, jitter,
//! loss), and the pacing of simulated time against wall time (`time.rate`).
//!
//! Every draw is a pure function of the scenario's seed, the link and the state's label — not
//! of when anything happened — so the same scenario loses the same states and gives them the
//! same extra delay in every run, and a replay needs only what the agents recorded.

use std::time::{SystemTime, UNIX_EPOCH};

use crate::scenario::{ANY_SWARM, LinkSpec, Scenario};

/// One directed link's impairment, in nanoseconds of wall time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Impairment {
    pub delay_ns: u64,
    pub jitter_ns: u64,
    pub loss: f64,
}

/// What a link does to one state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// It arrives this long after its publication.
    Arrives { after_ns: u64 },
    /// It never arrives.
    Lost,
}

impl Impairment {
    fn of(spec: &LinkSpec) -> Self {
        Impairment {
            delay_ns: (spec.delay_ms * 1e6).round() as u64,
            jitter_ns: (spec.jitter_ms * 1e6).round() as u64,
            loss: spec.loss,
        }
    }

    /// Whether the link changes anything.
    pub fn is_ideal(&self) -> bool {
        self.delay_ns == 0 && self.jitter_ns == 0 && self.loss == 0.0
    }

    /// The fate of the state labelled `label` on the link `from` → `to` of a run seeded `seed`.
    pub fn fate(&self, seed: u64, from: usize, to: usize, label: u64) -> Fate {
        if self.is_ideal() {
            return Fate::Arrives { after_ns: 0 };
        }
        let draw = |stream: u64| {
            let h = splitmix64(
                seed ^ splitmix64(stream ^ splitmix64(((from as u64) << 32) | to as u64)),
            );
            splitmix64(h ^ label)
        };
        if self.loss > 0.0 && unit(draw(LOSS_STREAM)) < self.loss {
            return Fate::Lost;
        }
        let jitter = match self.jitter_ns {
            0 => 0,
            j => draw(JITTER_STREAM) % (j + 1),
        };
        Fate::Arrives {
            after_ns: self.delay_ns + jitter,
        }
    }
}

const LOSS_STREAM: u64 = 0x6c6f_7373;
const JITTER_STREAM: u64 = 0x6a69_7474;

/// SplitMix64's finaliser: a well-mixed 64-bit hash of `x`.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A number in [0, 1) from the top 53 bits of `h`.
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Every directed link of a run: `of(from, to)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Links {
    swarms: usize,
    seed: u64,
    /// By receiver: the links into `to` are `table[to * swarms..][..swarms]`, the ones an
    /// agent looks up every round, side by side.
    table: Vec<Impairment>,
    /// No link changes anything (the usual run): what a round asks of every peer's state,
    /// answered without a look at the table.
    all_ideal: bool,
}

impl Links {
    /// The links of `s`: for each pair of swarms the most specific matching `[[link]]` table
    /// (both names, then `from` alone, then `to` alone, then neither; the last of equals).
    pub fn of(s: &Scenario) -> Self {
        let k = s.swarm.len();
        let mut table = vec![Impairment::default(); k * k];
        for from in 0..k {
            for to in (0..k).filter(|&to| to != from) {
                let matching = |spec: &&LinkSpec| {
                    matches(&spec.from, &s.swarm[from].name) && matches(&spec.to, &s.swarm[to].name)
                };
                let best = s
                    .link
                    .iter()
                    .filter(matching)
                    .enumerate()
                    .max_by_key(|(i, spec)| (specificity(spec), *i));
                if let Some((_, spec)) = best {
                    table[to * k + from] = Impairment::of(spec);
                }
            }
        }
        Links {
            swarms: k,
            seed: s.seed,
            all_ideal: table.iter().all(Impairment::is_ideal),
            table,
        }
    }

    pub fn of_link(&self, from: usize, to: usize) -> Impairment {
        self.table[to * self.swarms + from]
    }

    /// When the state labelled `label` of swarm `from`, published at `published_ns`, is
    /// delivered to swarm `to`'s agent (Unix ns), or None when it is lost — never when
    /// `lossless` (a lockstep round, or a receiver that has heard nothing of `from` yet: it
    /// gets the state after the delay). 0 on an ideal link: the clocks of two hosts need not
    /// agree for a state to be read as soon as it is there.
    pub fn delivery(
        &self,
        (from, to): (usize, usize),
        label: u64,
        published_ns: u64,
        lossless: bool,
    ) -> Option<u64> {
        if self.all_ideal {
            return Some(0);
        }
        let link = self.of_link(from, to);
        if link.is_ideal() {
            return Some(0);
        }
        match link.fate(self.seed, from, to, label) {
            Fate::Arrives { after_ns } => Some(published_ns + after_ns),
            Fate::Lost if lossless => Some(published_ns + link.delay_ns),
            Fate::Lost => None,
        }
    }

    /// The fate of the state labelled `label` of swarm `from` at swarm `to`'s agent.
    pub fn fate(&self, from: usize, to: usize, label: u64) -> Fate {
        self.of_link(from, to).fate(self.seed, from, to, label)
    }

    /// Whether no link changes anything.
    pub fn all_ideal(&self) -> bool {
        self.all_ideal
    }
}

fn matches(pattern: &str, name: &str) -> bool {
    pattern == ANY_SWARM || pattern == name
}

/// Both names beat `from` alone, which beats `to` alone, which beats neither.
fn specificity(spec: &LinkSpec) -> u8 {
    2 * u8::from(spec.from != ANY_SWARM) + u8::from(spec.to != ANY_SWARM)
}

/// Wall time now, in nanoseconds since the Unix epoch: states carry it from one process (and
/// host) to another, which only a clock they share can compare.
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// `time.rate`: simulated time against wall time from the run's go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pace {
    go_unix_ns: u64,
    /// Wall nanoseconds per simulated second; None runs as fast as possible.
    ns_per_second: Option<f64>,
}

impl Pace {
    pub fn new(rate: f64, go_unix_ns: u64) -> Self {
        Pace {
            go_unix_ns,
            ns_per_second: (rate > 0.0).then(|| 1e9 / rate),
        }
    }

    /// The wall time (Unix ns) at which simulated time `t` is due; None when unpaced.
    pub fn due(&self, t: f64) -> Option<u64> {
        self.ns_per_second
            .map(|per| self.go_unix_ns + (t * per).round() as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(links: &str) -> Scenario {
        let text = format!(
            "[[swarm]]\nname = \"red\"\ncount = 1\ntarget = {{ center = [1.0, 1.0] }}\nstart = {{ positions = [[0.0, 0.0]] }}\n\
             [[swarm]]\nname = \"blue\"\ncount = 1\ntarget = {{ center = [5.0, 1.0] }}\nstart = {{ positions = [[9.0, 0.0]] }}\n\
             [[swarm]]\nname = \"green\"\ncount = 1\ntarget = {{ center = [5.0, 9.0] }}\nstart = {{ positions = [[9.0, 9.0]] }}\n{links}"
        );
        toml::from_str(&text).expect("test scenario")
    }

    #[test]
    fn the_most_specific_table_wins() {
        let s = scenario(
            "[[link]]\ndelay_ms = 1\n\
             [[link]]\nto = \"blue\"\ndelay_ms = 2\n\
             [[link]]\nfrom = \"red\"\ndelay_ms = 3\n\
             [[link]]\nfrom = \"red\"\nto = \"blue\"\ndelay_ms = 4\n\
             [[link]]\ndelay_ms = 5\n",
        );
        let links = Links::of(&s);
        let ms = |from, to| links.of_link(from, to).delay_ns / 1_000_000;
        assert_eq!(ms(0, 1), 4, "red → blue: both names");
        assert_eq!(ms(0, 2), 3, "red → green: from alone");
        assert_eq!(ms(2, 1), 2, "green → blue: to alone");
        assert_eq!(ms(1, 2), 5, "blue → green: the last of the catch-alls");
    }

    #[test]
    fn draws_are_reproducible_bounded_and_near_their_rates() {
        let s = scenario("[[link]]\ndelay_ms = 5\njitter_ms = 2\nloss = 0.1\n");
        let links = Links::of(&s);
        let mut lost = 0;
        let mut jitters = std::collections::BTreeSet::new();
        for label in 0..20_000 {
            let fate = links.fate(0, 1, label);
            assert_eq!(
                fate,
                links.fate(0, 1, label),
                "a draw depends on its inputs only"
            );
            match fate {
                Fate::Lost => lost += 1,
                Fate::Arrives { after_ns } => {
                    assert!((5_000_000..=7_000_000).contains(&after_ns), "{after_ns}");
                    jitters.insert(after_ns / 100_000);
                }
            }
        }
        assert!(
            (1_700..2_300).contains(&lost),
            "lost {lost} of 20000 at 10 %"
        );
        assert!(
            jitters.len() > 15,
            "jitter spreads over its range: {jitters:?}"
        );
        let other = links.fate(1, 0, 7);
        let same = (0..64).all(|l| links.fate(1, 0, l) == links.fate(0, 1, l));
        assert!(!same, "the two directions draw apart ({other:?})");
    }

    #[test]
    fn an_ideal_link_delivers_at_once() {
        let links = Links::of(&scenario(""));
        assert!(links.all_ideal());
        assert_eq!(links.fate(2, 0, 3), Fate::Arrives { after_ns: 0 });
    }

    #[test]
    fn one_impaired_link_is_looked_up_and_the_others_deliver_at_once() {
        let links = Links::of(&scenario(
            "[[link]]\nfrom = \"red\"\nto = \"blue\"\ndelay_ms = 2\n",
        ));
        assert!(!links.all_ideal());
        let at = |from, to| links.delivery((from, to), 9, 1_000, true);
        assert_eq!(at(0, 1), Some(2_001_000), "red → blue is delayed");
        assert_eq!(at(1, 0), Some(0), "blue → red is ideal");
        assert_eq!(at(2, 1), Some(0), "green → blue is ideal");
        let ideal = Links::of(&scenario(""));
        assert_eq!(ideal.delivery((0, 1), 9, 1_000, true), Some(0));
    }

    #[test]
    fn pacing_maps_simulated_time_to_wall_time() {
        assert_eq!(Pace::new(0.0, 10).due(3.0), None);
        assert_eq!(Pace::new(1.0, 10).due(3.0), Some(3_000_000_010));
        assert_eq!(Pace::new(10.0, 0).due(1.0), Some(100_000_000));
    }
}
