//! The plan of a sweep: the Cartesian product of the `--set` values times the seeds, each
//! point a whole scenario, validated as `lbcs-world run` would validate it before any run
//! starts; the points' labels, the share of a shard, and the identity that tells one sweep
//! from another.

use std::path::Path;

use lbcs::error::Failure;
use lbcs::scenario::{self, Overrides, Source};
use toml::{Table, Value};

use super::keys::{self, Place, Step};

/// One `--set KEY=V1,V2,…`: the key, where it lands, and its values.
#[derive(Debug, Clone)]
pub struct Dimension {
    pub key: String,
    places: Vec<Place>,
    values: Vec<Value>,
    /// The values as the table writes them.
    pub texts: Vec<String>,
}

/// One run of the plan (two with `--chaos`: the point and its faulted twin).
#[derive(Debug, Clone)]
pub struct Point {
    pub index: usize,
    /// Per dimension, the index of this point's value.
    pub coords: Vec<usize>,
    pub seed: u64,
    /// `<index>-<short label>`: the run directory's name.
    pub name: String,
    /// The scenario the run is started with (`scenario-in.toml`).
    pub input: String,
    /// The resolved scenario the run writes (`scenario.toml`), fault-free and with `--chaos`.
    pub resolved: String,
    pub chaos_resolved: Option<String>,
    pub swarms: Vec<String>,
}

/// `--shard I/N`: shard I (counted from 1) of N.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// Whether a point belongs to this shard: every N-th from the I-th, so each shard gets
    /// a share of every part of the product.
    pub fn owns(&self, point: usize) -> bool {
        point % self.count == self.index - 1
    }
}

#[derive(Debug, Clone)]
pub struct Plan {
    /// Where the base scenario came from, for `sweep.json`.
    pub source: String,
    /// The base scenario's file (None: the embedded paper scenario), for messages.
    path: Option<std::path::PathBuf>,
    pub dims: Vec<Dimension>,
    pub seeds: Option<Vec<u64>>,
    pub chaos: Option<u32>,
    pub points: Vec<Point>,
    /// FNV-1a of the keys, values, seeds, chaos and every point's resolved scenario.
    pub identity: String,
}

/// What the command line asks for.
#[derive(Debug, Clone, Default)]
pub struct Request<'a> {
    pub scenario: Option<&'a Path>,
    pub sets: &'a [String],
    pub seeds: Option<&'a str>,
    pub chaos: Option<u32>,
}

fn flag_error(flag: &str, what: impl std::fmt::Display, fix: impl std::fmt::Display) -> Failure {
    Failure::bad_input(format!("error: flag `{flag}`: {what}\n  fix: {fix}"))
}

impl Plan {
    /// Builds and validates every point of the plan; the first bad key, value or point is
    /// the error (exit 2), before anything runs.
    pub fn build(req: &Request) -> Result<Plan, Failure> {
        let base_resolved = scenario::load(req.scenario, &Overrides::default())?;
        let (text, source) = match req.scenario {
            None => (
                scenario::PAPER_TOML.to_string(),
                "the embedded paper scenario".to_string(),
            ),
            Some(p) => (
                std::fs::read_to_string(p).map_err(|e| lbcs::error::io_failure("read", p, e))?,
                p.display().to_string(),
            ),
        };
        let base: Table = toml::from_str(&text)
            .map_err(|e| Failure::bad_input(format!("error: scenario `{source}`: {e}")))?;
        let defaults = match Value::try_from(&base_resolved.scenario) {
            Ok(Value::Table(t)) => t,
            other => {
                return Err(Failure::runtime(format!(
                    "cannot read the scenario's defaults: {other:?}"
                )));
            }
        };
        let dims = dimensions(req.sets, &base, &defaults)?;
        let seeds = match req.seeds {
            None => None,
            Some(text) if dims.iter().any(|d| d.key == "seed") => {
                return Err(flag_error(
                    "--seeds",
                    format!("`--seeds {text}` and `--set seed=…` both sweep the seed"),
                    "give the seeds once, with --seeds A..B or with --set seed=…",
                ));
            }
            Some(text) => Some(parse_seeds(text)?),
        };
        let mut plan = Plan {
            source,
            path: req.scenario.map(Path::to_path_buf),
            dims,
            seeds,
            chaos: req.chaos,
            points: Vec::new(),
            identity: String::new(),
        };
        let base = Value::Table(base);
        let defaults = Value::Table(defaults);
        let coords = plan.coordinates();
        for (index, (coords, seed)) in coords.into_iter().enumerate() {
            let point = plan.point(index, coords, seed, &base, &defaults, coords_total(&plan))?;
            plan.points.push(point);
        }
        plan.identity = plan.fingerprint();
        Ok(plan)
    }

    /// Every point's value indices and seed, in index order: the first key varies slowest,
    /// the seed fastest.
    fn coordinates(&self) -> Vec<(Vec<usize>, Option<u64>)> {
        let mut all: Vec<Vec<usize>> = vec![Vec::new()];
        for d in &self.dims {
            all = all
                .into_iter()
                .flat_map(|c| {
                    (0..d.values.len()).map(move |i| {
                        let mut c = c.clone();
                        c.push(i);
                        c
                    })
                })
                .collect();
        }
        let seeds: Vec<Option<u64>> = match &self.seeds {
            None => vec![None],
            Some(s) => s.iter().copied().map(Some).collect(),
        };
        all.into_iter()
            .flat_map(|c| seeds.iter().map(move |&s| (c.clone(), s)))
            .collect()
    }

    fn point(
        &self,
        index: usize,
        coords: Vec<usize>,
        seed: Option<u64>,
        base: &Value,
        defaults: &Value,
        total: usize,
    ) -> Result<Point, Failure> {
        let mut doc = base.clone();
        for (d, &i) in self.dims.iter().zip(&coords) {
            for place in &d.places {
                keys::assign(&mut doc, place, d.values[i].clone(), defaults);
            }
        }
        if let Some(seed) = seed {
            let place = [Step::Key("seed".into())];
            keys::assign(&mut doc, &place, Value::Integer(seed as i64), defaults);
        }
        let input = toml::to_string(&doc)
            .map_err(|e| Failure::runtime(format!("cannot write sweep point {index}: {e}")))?;
        let settings = self.settings(&coords, seed);
        let resolve = |chaos: Option<u32>| {
            let overrides = Overrides {
                chaos,
                ..Overrides::default()
            };
            let source = match &self.path {
                None => Source::Embedded,
                Some(p) => Source::File(p.display().to_string()),
            };
            scenario::parse(&input, source, &overrides)
                .and_then(|r| crate::faults::check(&r).map(|()| r))
                .map_err(|f| point_error(index, &settings, chaos, f))
        };
        let r = resolve(None)?;
        let chaos_resolved = match self.chaos {
            Some(n) => Some(resolve(Some(n))?.to_toml()),
            None => None,
        };
        Ok(Point {
            index,
            name: format!(
                "{index:0w$}-{}",
                self.label(&coords, seed),
                w = digits(total)
            ),
            seed: r.scenario.seed,
            coords,
            input,
            resolved: r.to_toml(),
            chaos_resolved,
            swarms: r.scenario.swarm.iter().map(|s| s.name.clone()).collect(),
        })
    }

    /// `swarm.*.gains.alpha = 25, seed = 2`: what a point sets, for messages.
    fn settings(&self, coords: &[usize], seed: Option<u64>) -> String {
        let mut parts: Vec<String> = self
            .dims
            .iter()
            .zip(coords)
            .map(|(d, &i)| format!("{} = {}", d.key, d.texts[i]))
            .collect();
        parts.extend(seed.map(|s| format!("seed = {s}")));
        match parts.is_empty() {
            true => "no changes".into(),
            false => parts.join(", "),
        }
    }

    /// The short label of a run directory: the values that vary, each after the shortest
    /// tail of its key that tells it from the other keys (`alpha_25-seed_2`).
    fn label(&self, coords: &[usize], seed: Option<u64>) -> String {
        let varying: Vec<(&Dimension, usize)> = self
            .dims
            .iter()
            .zip(coords)
            .filter(|(d, _)| d.values.len() > 1)
            .map(|(d, &i)| (d, i))
            .collect();
        let keys: Vec<&str> = varying.iter().map(|(d, _)| d.key.as_str()).collect();
        let mut parts: Vec<String> = varying
            .iter()
            .map(|(d, i)| {
                let value = d.texts[*i].strip_suffix(".0").unwrap_or(&d.texts[*i]);
                format!("{}_{value}", short_key(&d.key, &keys))
            })
            .collect();
        if self.seeds.as_ref().is_some_and(|s| s.len() > 1) {
            parts.extend(seed.map(|s| format!("seed_{s}")));
        }
        let label: String = match parts.is_empty() {
            true => "run".into(),
            false => parts.join("-"),
        };
        let clean: String = label
            .chars()
            .map(
                |c| match c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-' | '+') {
                    true => c,
                    false => '_',
                },
            )
            .collect();
        clean.chars().take(80).collect()
    }

    fn fingerprint(&self) -> String {
        let mut h = Fnv::default();
        h.write("lbcs sweep 1\n");
        for d in &self.dims {
            h.write(&d.key);
            for t in &d.texts {
                h.write(t);
            }
        }
        h.write(&format!("{:?}{:?}", self.seeds, self.chaos));
        for p in &self.points {
            h.write(&p.resolved);
        }
        format!("{:016x}", h.0)
    }

    /// Swarm names over every point, in order of first appearance (the arrival columns).
    pub fn swarm_names(&self) -> Vec<String> {
        let mut names: Vec<String> = Vec::new();
        for p in &self.points {
            for n in &p.swarms {
                if !names.contains(n) {
                    names.push(n.clone());
                }
            }
        }
        names
    }
}

fn coords_total(plan: &Plan) -> usize {
    plan.dims.iter().map(|d| d.values.len()).product::<usize>()
        * plan.seeds.as_ref().map_or(1, Vec::len)
}

/// Digits of the largest index, at least 3, so that directories sort in index order.
fn digits(total: usize) -> usize {
    total.saturating_sub(1).to_string().len().max(3)
}

fn short_key(key: &str, all: &[&str]) -> String {
    let parts: Vec<&str> = key.split('.').filter(|p| *p != "*").collect();
    // A tail that is only indices (`center.0` → `0`) says nothing: start at a name.
    let named = parts
        .iter()
        .rposition(|p| p.parse::<usize>().is_err())
        .map_or(1, |i| parts.len() - i);
    for n in named..=parts.len() {
        let tail = parts[parts.len() - n..].join(".");
        let clash = all.iter().filter(|k| **k != key).any(|k| {
            let other: Vec<&str> = k.split('.').filter(|p| *p != "*").collect();
            other.len() >= n && other[other.len() - n..].join(".") == tail
        });
        if !clash {
            return tail;
        }
    }
    parts.join(".")
}

/// A point that is not a valid scenario: which one, and the scenario's own message. Its line
/// and column would point into a document the user never saw, so they are left out; the
/// field it names is the one to look at.
fn point_error(index: usize, settings: &str, chaos: Option<u32>, f: Failure) -> Failure {
    let mut message = f.message.replacen("error: ", "", 1);
    if let (Some(at), Some(field)) = (message.find(", line "), message.find(", field "))
        && at < field
    {
        message.replace_range(at..field, "");
    }
    let with_chaos = chaos.map_or(String::new(), |n| format!(" with --chaos {n}"));
    Failure {
        code: f.code,
        message: format!(
            "error: flag `--set`: sweep point {index} ({settings}){with_chaos} is not a valid scenario: {message}"
        ),
    }
}

fn dimensions(sets: &[String], base: &Table, defaults: &Table) -> Result<Vec<Dimension>, Failure> {
    let mut dims: Vec<Dimension> = Vec::new();
    for set in sets {
        let Some((key, values)) = set.split_once('=') else {
            return Err(flag_error(
                "--set",
                format!("`{set}` has no `=`"),
                "write it as KEY=V1,V2,…, e.g. --set swarm.*.gains.alpha=25,50",
            ));
        };
        let key = key.trim();
        let bad_key =
            |e: keys::KeyError| flag_error("--set", format!("key `{key}`: {}", e.what), e.fix);
        let target = keys::resolve(key, base, defaults).map_err(bad_key)?;
        let texts: Vec<&str> = values.split(',').map(str::trim).collect();
        if texts.iter().any(|t| t.is_empty()) {
            return Err(flag_error(
                "--set",
                format!("key `{key}`: `{values}` holds an empty value"),
                "give the values separated by commas, e.g. 25,50",
            ));
        }
        let values = texts
            .iter()
            .map(|t| keys::parse_value(t, target.kind))
            .collect::<Result<Vec<_>, _>>()
            .map_err(bad_key)?;
        if let Some(other) = dims
            .iter()
            .find(|d| d.places.iter().any(|p| target.places.contains(p)))
        {
            let both = target
                .places
                .iter()
                .find(|p| other.places.contains(p))
                .map(|p| keys::place_text(p))
                .unwrap_or_default();
            return Err(flag_error(
                "--set",
                format!("keys `{}` and `{key}` both set `{both}`", other.key),
                "set every value with one --set only",
            ));
        }
        dims.push(Dimension {
            key: key.to_string(),
            places: target.places,
            texts: values.iter().map(keys::value_text).collect(),
            values,
        });
    }
    Ok(dims)
}

/// `--seeds A..B` (A to B − 1, as a Rust range), `A..=B` (A to B) or `A`.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, Failure> {
    let bad = |why: &str| {
        flag_error(
            "--seeds",
            format!("`{text}` {why}"),
            "write a range of seeds as A..B (A to B-1) or A..=B (A to B), e.g. --seeds 1..5, or one seed A",
        )
    };
    let num = |t: &str| {
        t.trim()
            .parse::<u64>()
            .map_err(|_| bad("is not a range of seeds"))
    };
    let (a, b) = if let Some((a, b)) = text.split_once("..=") {
        (
            num(a)?,
            num(b)?.checked_add(1).ok_or_else(|| bad("is too large"))?,
        )
    } else if let Some((a, b)) = text.split_once("..") {
        (num(a)?, num(b)?)
    } else {
        let a = num(text)?;
        (a, a + 1)
    };
    if b <= a {
        return Err(bad("holds no seed"));
    }
    if b - a > 100_000 {
        return Err(bad("holds more than 100000 seeds"));
    }
    Ok((a..b).collect())
}

/// `--shard I/N`, I counted from 1 (Slurm's `--array=1-N` gives I = $SLURM_ARRAY_TASK_ID).
pub fn parse_shard(text: &str) -> Result<Shard, Failure> {
    let bad = |why: String| {
        flag_error(
            "--shard",
            why,
            "write I/N with 1 <= I <= N, shards counted from 1 (with Slurm: --array=1-N and --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT)",
        )
    };
    let parsed = text.split_once('/').and_then(|(i, n)| {
        Some((
            i.trim().parse::<usize>().ok()?,
            n.trim().parse::<usize>().ok()?,
        ))
    });
    match parsed {
        None => Err(bad(format!("`{text}` is not I/N"))),
        Some((0, _)) => Err(bad(format!(
            "`{text}`: shards are counted from 1, so 0 is no shard"
        ))),
        Some((i, n)) if i > n => Err(bad(format!("`{text}`: there is no shard {i} of {n}"))),
        Some((index, count)) => Ok(Shard { index, count }),
    }
}

/// FNV-1a, 64 bits: a stable fingerprint (the same on every platform and build), enough to
/// tell sweeps apart; not a defence against anyone forging one.
#[derive(Debug)]
struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn write(&mut self, text: &str) {
        for b in text.bytes().chain([0xff]) {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sets(s: &[&str]) -> Vec<String> {
        s.iter().map(|s| s.to_string()).collect()
    }

    fn plan(s: &[&str], seeds: Option<&str>) -> Result<Plan, Failure> {
        let sets = sets(s);
        Plan::build(&Request {
            scenario: None,
            sets: &sets,
            seeds,
            chaos: None,
        })
    }

    #[test]
    fn the_product_times_the_seeds_first_key_slowest() {
        let p = plan(
            &[
                "swarm.*.gains.alpha=25,50",
                "time.t_end=5",
                "swarm.red.gains.beta=5,10",
            ],
            Some("1..=2"),
        )
        .unwrap();
        assert_eq!(p.points.len(), 8);
        let names: Vec<&str> = p.points.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names[0], "000-alpha_25-beta_5-seed_1");
        assert_eq!(names[1], "001-alpha_25-beta_5-seed_2");
        assert_eq!(names[7], "007-alpha_50-beta_10-seed_2");
        assert_eq!(short_key("swarm.red.target.center.0", &[]), "center.0");
        assert_eq!(
            short_key("swarm.red.gains.alpha", &["swarm.blue.gains.alpha"]),
            "red.gains.alpha"
        );
        let last = &p.points[7];
        assert_eq!(last.seed, 2);
        assert!(last.input.contains("alpha = 50.0"), "{}", last.input);
        assert!(last.resolved.contains("t_end = 5.0"));
    }

    #[test]
    fn the_identity_follows_the_plan() {
        let a = plan(&["time.t_end=5,10"], None).unwrap();
        let b = plan(&["time.t_end=5,10"], None).unwrap();
        let c = plan(&["time.t_end=5,20"], None).unwrap();
        assert_eq!(a.identity, b.identity);
        assert_ne!(a.identity, c.identity);
    }

    #[test]
    fn bad_keys_values_and_points_are_bad_input_naming_the_key() {
        let e = plan(&["time.dtt=1"], None).unwrap_err();
        assert_eq!(e.code, 2);
        assert!(e.message.contains("key `time.dtt`"), "{}", e.message);
        let e = plan(&["swarm.blue.count=2.5"], None).unwrap_err();
        assert!(
            e.message.contains("`2.5` is not an integer"),
            "{}",
            e.message
        );
        let e = plan(&["swarm.*.gains.mu=0.001,-1"], None).unwrap_err();
        assert_eq!(e.code, 2);
        assert!(
            e.message
                .contains("sweep point 1 (swarm.*.gains.mu = -1.0)")
                && e.message.contains("swarm[0].gains.mu")
                && !e.message.contains(", line "),
            "{}",
            e.message
        );
        let e = plan(&["seed=1,2"], Some("1..3")).unwrap_err();
        assert!(e.message.contains("--seeds"), "{}", e.message);
        let e = plan(&["swarm.*.gains.alpha=1", "swarm.red.gains.alpha=2"], None).unwrap_err();
        assert!(
            e.message.contains("both set `swarm[0].gains.alpha`"),
            "{}",
            e.message
        );
        assert!(plan(&["time.dt"], None).is_err());
        assert!(plan(&["time.dt=0.1,"], None).is_err());
    }

    #[test]
    fn seeds_and_shards_parse_with_their_conventions() {
        assert_eq!(parse_seeds("1..4").unwrap(), [1, 2, 3]);
        assert_eq!(parse_seeds("1..=4").unwrap(), [1, 2, 3, 4]);
        assert_eq!(parse_seeds("7").unwrap(), [7]);
        assert!(parse_seeds("4..4").is_err());
        assert!(parse_seeds("a..b").is_err());
        assert_eq!(parse_shard("2/3").unwrap(), Shard { index: 2, count: 3 });
        assert!(
            parse_shard("0/3")
                .unwrap_err()
                .message
                .contains("counted from 1")
        );
        assert!(parse_shard("4/3").is_err());
        assert!(parse_shard("x").is_err());
        let shards: Vec<Shard> = (1..=3).map(|index| Shard { index, count: 3 }).collect();
        for point in 0..10 {
            assert_eq!(shards.iter().filter(|s| s.owns(point)).count(), 1);
        }
    }
}
