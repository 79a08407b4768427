//! The model of DESIGN §1 checked from outside:
//!
//! * the closed-form gradient (`Evaluation::gradients`) against Richardson-extrapolated central
//!   finite differences of `Model::lyapunov`, on a few hundred random feasible configurations
//!   (K = 1..4 swarms, 1..12 individuals each, per-swarm radii and gains, 0..3 disk obstacles,
//!   near-contact gaps of ~1e-3 in Q, W and O, and swarms sitting exactly on their target);
//! * T_k, S_k and L against a naive O(N²) transcription of the formulas (ordered pairs, exactly
//!   as eq. (10) reads);
//! * the identity L̇ = ∇L·ẋ = −Σ(vx²/μ + vy²/φ) along the controller of eq. (13).
//!
//! Every configuration comes from a seeded ChaCha8 stream, so a failure is reproducible by its
//! index.

use lbcs::model::{Gains, Model, Obstacle, SwarmParams, SwarmPositions};
use nalgebra::Vector2;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

/// Random configurations (in addition to the hand-built on-target ones).
const RANDOM_CONFIGS: usize = 240;

/// Gradient tolerance: |fd − g| ≤ GRAD_RTOL·‖∇L‖∞ + the finite differences' own error bound
/// (truncation estimate + round-off bound, see [`derivative`]), but never more than
/// GRAD_CAP·‖∇L‖∞ however large that bound says the FD error may be.
const GRAD_RTOL: f64 = 1e-9;
const GRAD_CAP: f64 = 1e-7;

/// Directional-derivative tolerance, relative to |Σ(v²/μ + w²/φ)|, plus the same FD bound,
/// capped the same way.
const FLOW_RTOL: f64 = 1e-9;
const FLOW_CAP: f64 = 1e-7;

/// T_k, S_k and L against the naive transcription, relative.
const PARTS_RTOL: f64 = 1e-12;

/// Step levels of [`derivative`]: h0, h0/2, …, h0/2^(FD_LEVELS−1).
const FD_LEVELS: usize = 10;

/// Largest finite-difference step (for configurations far from any contact).
const MAX_STEP: f64 = 1.0 / 16.0;

// ---------------------------------------------------------------------------------------------
// Random numbers

struct Gen(ChaCha8Rng);

impl Gen {
    fn new(seed: u64) -> Self {
        Gen(ChaCha8Rng::seed_from_u64(seed))
    }

    /// Uniform in [0, 1) from 53 random bits.
    fn unit(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }

    /// Uniform integer in a..=b.
    fn int(&mut self, a: usize, b: usize) -> usize {
        (a + (self.unit() * (b - a + 1) as f64) as usize).min(b)
    }

    fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Gain in [a, b], zero with probability 0.1 (gains may be 0 by DESIGN §1).
    fn gain(&mut self, a: f64, b: f64) -> f64 {
        if self.chance(0.1) {
            0.0
        } else {
            self.range(a, b)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Naive transcription of DESIGN §1

/// ½(|a − b|² − contact²), written exactly as the formulas read.
fn half_gap(ax: f64, ay: f64, bx: f64, by: f64, contact: f64) -> f64 {
    0.5 * ((ax - bx).powi(2) + (ay - by).powi(2) - contact * contact)
}

struct Parts {
    t: Vec<f64>,
    s: Vec<f64>,
    l: f64,
}

/// T_k, S_k and L by the formulas of DESIGN §1, over ordered pairs, with no shared code.
/// Indexed loops on purpose: they read like the sums they transcribe.
#[allow(clippy::needless_range_loop)]
fn naive(model: &Model, pos: &[SwarmPositions]) -> Parts {
    let k_count = model.swarms.len();
    let centroid = |k: usize| {
        let n = pos[k].xs.len() as f64;
        (
            pos[k].xs.iter().sum::<f64>() / n,
            pos[k].ys.iter().sum::<f64>() / n,
        )
    };
    let mut t = Vec::new();
    let mut s = Vec::new();
    for k in 0..k_count {
        let sk = &model.swarms[k];
        let g = sk.gains;
        let (cx, cy) = centroid(k);
        t.push(0.5 * ((cx - sk.target.x).powi(2) + (cy - sk.target.y).powi(2)));
        let mut sum = 0.0;
        let n = pos[k].xs.len();
        for i in 0..n {
            let (xi, yi) = (pos[k].xs[i], pos[k].ys[i]);
            for j in 0..n {
                if j != i {
                    let q = half_gap(xi, yi, pos[k].xs[j], pos[k].ys[j], 2.0 * sk.radius);
                    sum += g.beta / q;
                }
            }
            for l in 0..k_count {
                if l != k {
                    for j in 0..pos[l].xs.len() {
                        let rsum = sk.radius + model.swarms[l].radius;
                        let w = half_gap(xi, yi, pos[l].xs[j], pos[l].ys[j], rsum);
                        sum += g.lambda / w;
                    }
                }
            }
            for ob in &model.obstacles {
                let o = half_gap(xi, yi, ob.center.x, ob.center.y, sk.radius + ob.radius);
                sum += g.eta / o;
            }
            let r = 0.5 * ((xi - cx).powi(2) + (yi - cy).powi(2));
            sum += g.gamma * r;
        }
        s.push(sum);
    }
    let l = (0..k_count)
        .map(|k| t[k] * (model.swarms[k].gains.alpha + s[k]))
        .sum();
    Parts { t, s, l }
}

/// Smallest gap between disk edges (distance − contact distance) over every Q, W and O pair,
/// and the smallest of the Q, W, O values themselves.
fn smallest_gaps(model: &Model, pos: &[SwarmPositions]) -> (f64, f64) {
    let mut dist_gap = f64::INFINITY;
    let mut value = f64::INFINITY;
    let mut see = |ax: f64, ay: f64, bx: f64, by: f64, contact: f64| {
        let d = (ax - bx).hypot(ay - by);
        dist_gap = dist_gap.min(d - contact);
        value = value.min(half_gap(ax, ay, bx, by, contact));
    };
    for (k, a) in pos.iter().enumerate() {
        let rk = model.swarms[k].radius;
        for i in 0..a.len() {
            for j in i + 1..a.len() {
                see(a.xs[i], a.ys[i], a.xs[j], a.ys[j], 2.0 * rk);
            }
            for (l, b) in pos.iter().enumerate().skip(k + 1) {
                for j in 0..b.len() {
                    see(
                        a.xs[i],
                        a.ys[i],
                        b.xs[j],
                        b.ys[j],
                        rk + model.swarms[l].radius,
                    );
                }
            }
            for ob in &model.obstacles {
                see(a.xs[i], a.ys[i], ob.center.x, ob.center.y, rk + ob.radius);
            }
        }
    }
    (dist_gap, value)
}

// ---------------------------------------------------------------------------------------------
// Configurations

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Near {
    None,
    Q,
    W,
    O,
}

struct Config {
    label: String,
    model: Model,
    pos: Vec<SwarmPositions>,
    near: Near,
    on_target: bool,
}

fn random_gains(r: &mut Gen) -> Gains {
    Gains {
        alpha: r.gain(0.0, 100.0),
        beta: r.gain(0.1, 20.0),
        gamma: r.gain(0.0, 1.0),
        lambda: r.gain(0.1, 20.0),
        eta: r.gain(0.1, 20.0),
        mu: 10f64.powf(r.range(-4.0, -1.0)),
        phi: 10f64.powf(r.range(-4.0, -1.0)),
    }
}

/// Whether a disk of swarm `k` at (x, y) has Q/W/O ≥ `min_value` with every placed individual
/// (except those `skip` names) and every obstacle (except `skip_obstacle`).
fn clear_of(
    model: &Model,
    pos: &[SwarmPositions],
    (k, x, y): (usize, f64, f64),
    min_value: f64,
    skip: impl Fn(usize, usize) -> bool,
    skip_obstacle: Option<usize>,
) -> bool {
    let rk = model.swarms[k].radius;
    let individuals = pos.iter().enumerate().all(|(l, p)| {
        let contact = rk + model.swarms[l].radius;
        (0..p.len()).all(|j| skip(l, j) || half_gap(x, y, p.xs[j], p.ys[j], contact) >= min_value)
    });
    individuals
        && model.obstacles.iter().enumerate().all(|(o, ob)| {
            Some(o) == skip_obstacle
                || half_gap(x, y, ob.center.x, ob.center.y, rk + ob.radius) >= min_value
        })
}

/// A random configuration: K swarms of 1..12, 0..3 obstacles; `near` asks for one pair (or an
/// individual and an obstacle) at a gap of ~1e-3; `on_target` puts swarm 0 exactly on its
/// target (its centroid equals g_0 bit for bit, so T_0 = 0).
fn random_config(
    index: usize,
    r: &mut Gen,
    k: usize,
    obstacles: usize,
    near: Near,
    on_target: bool,
) -> Config {
    let counts: Vec<usize> = (0..k).map(|_| r.int(1, 12)).collect();
    let total: usize = counts.iter().sum();
    let side = 4.0 * ((total + 4 * obstacles) as f64).sqrt() + 14.0;
    let mut swarms: Vec<SwarmParams> = counts
        .iter()
        .map(|&n| SwarmParams {
            count: n,
            radius: r.range(0.2, 1.0),
            target: Vector2::new(r.range(-30.0, side + 30.0), r.range(-30.0, side + 30.0)),
            target_radius: 0.5,
            gains: random_gains(r),
        })
        .collect();
    let mut pos: Vec<SwarmPositions> = Vec::new();

    if on_target {
        // Centre and offsets on a grid of 1/4: every sum below is exact in f64, so the
        // computed centroid is exactly the target.
        let g = Vector2::new(
            (side * 2.0).round() / 4.0,
            (side * 2.0).round() / 4.0 + 1.25,
        );
        swarms[0].target = g;
        let n = counts[0];
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        if n % 2 == 1 {
            xs.push(g.x);
            ys.push(g.y);
        }
        let contact2 = (2.0 * swarms[0].radius).powi(2);
        let mut attempts = 0;
        while xs.len() < n {
            attempts += 1;
            assert!(
                attempts < 100_000,
                "config {index}: cannot place swarm 0 around its target"
            );
            let a = (r.range(-24.0, 24.0)).round() / 4.0;
            let b = (r.range(-24.0, 24.0)).round() / 4.0;
            let cand = [(g.x + a, g.y + b), (g.x - a, g.y - b)];
            let ok = (a, b) != (0.0, 0.0)
                && cand.iter().all(|&(x, y)| {
                    xs.iter()
                        .zip(&ys)
                        .all(|(px, py)| (x - px).powi(2) + (y - py).powi(2) - contact2 >= 1.0)
                })
                && (2.0 * a).powi(2) + (2.0 * b).powi(2) - contact2 >= 1.0;
            if ok {
                for (x, y) in cand {
                    xs.push(x);
                    ys.push(y);
                }
            }
        }
        pos.push(SwarmPositions { xs, ys });
    }

    let mut model = Model::new(swarms, Vec::new());
    // Obstacles first, clear of swarm 0 when it is pre-placed.
    let mut attempts = 0;
    while model.obstacles.len() < obstacles {
        attempts += 1;
        assert!(
            attempts < 100_000,
            "config {index}: cannot place the obstacles"
        );
        let ob = Obstacle {
            center: Vector2::new(r.range(0.0, side), r.range(0.0, side)),
            radius: r.range(0.5, 3.0),
        };
        let clear = pos.iter().enumerate().all(|(k, p)| {
            p.points().all(|q| {
                half_gap(
                    q.x,
                    q.y,
                    ob.center.x,
                    ob.center.y,
                    model.swarms[k].radius + ob.radius,
                ) >= 0.5
            })
        });
        if clear {
            model.obstacles.push(ob);
        }
    }
    for (kk, &n) in counts.iter().enumerate().skip(pos.len()) {
        let mut p = SwarmPositions::default();
        let mut attempts = 0;
        while p.len() < n {
            attempts += 1;
            assert!(
                attempts < 100_000,
                "config {index}: cannot place swarm {kk}"
            );
            let (x, y) = (r.range(0.0, side), r.range(0.0, side));
            let mut all = pos.clone();
            all.push(p.clone());
            if clear_of(&model, &all, (kk, x, y), 0.5, |_, _| false, None) {
                p.xs.push(x);
                p.ys.push(y);
            }
        }
        pos.push(p);
    }

    // One near contact at a gap Q, W or O of ~1e-3: move a (non-pre-placed) individual next to
    // a partner, in a random direction, and keep it only if every other gap stays ≥ 0.05.
    let mut achieved = Near::None;
    let first_movable = usize::from(on_target);
    'tries: for _ in 0..500 {
        if near == Near::None {
            break;
        }
        let k0 = r.int(first_movable, k - 1);
        let i = r.int(0, counts[k0] - 1);
        let gap = 10f64.powf(r.range(-3.3, -2.7));
        // The partner: an individual (l, j) or an obstacle o.
        let (partner, obstacle, px, py, contact) = match near {
            Near::Q => {
                let j = r.int(0, counts[k0] - 1);
                if j == i {
                    continue;
                }
                let c = 2.0 * model.swarms[k0].radius;
                (Some((k0, j)), None, pos[k0].xs[j], pos[k0].ys[j], c)
            }
            Near::W => {
                let l = r.int(0, k - 1);
                if l == k0 {
                    continue;
                }
                let j = r.int(0, counts[l] - 1);
                let c = model.swarms[k0].radius + model.swarms[l].radius;
                (Some((l, j)), None, pos[l].xs[j], pos[l].ys[j], c)
            }
            Near::O => {
                let o = r.int(0, obstacles - 1);
                let ob = model.obstacles[o];
                (
                    None,
                    Some(o),
                    ob.center.x,
                    ob.center.y,
                    model.swarms[k0].radius + ob.radius,
                )
            }
            Near::None => unreachable!(),
        };
        let d = (contact * contact + 2.0 * gap).sqrt();
        for _ in 0..20 {
            let a = r.range(0.0, std::f64::consts::TAU);
            let (x, y) = (px + d * a.cos(), py + d * a.sin());
            if half_gap(x, y, px, py, contact) <= 0.0 {
                continue;
            }
            // Every gap except the designated one must stay ≥ 0.05.
            let skip = |l: usize, j: usize| (l, j) == (k0, i) || Some((l, j)) == partner;
            if clear_of(&model, &pos, (k0, x, y), 0.05, skip, obstacle) {
                pos[k0].xs[i] = x;
                pos[k0].ys[i] = y;
                achieved = near;
                break 'tries;
            }
        }
    }

    Config {
        label: format!(
            "config {index}: K = {k}, counts {counts:?}, {obstacles} obstacle(s), near {achieved:?}, on_target {on_target}"
        ),
        model,
        pos,
        near: achieved,
        on_target,
    }
}

/// The whole test set: random configurations plus hand-built on-target ones.
fn configs() -> Vec<Config> {
    let mut r = Gen::new(0x1bc5_2024);
    let mut out = Vec::new();
    for index in 0..RANDOM_CONFIGS {
        let k = 1 + index % 4;
        let obstacles = if index % 3 == 0 { 0 } else { r.int(1, 3) };
        let mut kinds = vec![Near::None, Near::Q];
        if k >= 2 {
            kinds.push(Near::W);
        }
        if obstacles > 0 {
            kinds.push(Near::O);
        }
        let near = kinds[r.int(0, kinds.len() - 1)];
        out.push(random_config(index, &mut r, k, obstacles, near, false));
    }
    // Swarm 0 exactly on its target, alone and with company, with and without obstacles and
    // near contacts.
    let mut index = RANDOM_CONFIGS;
    for k in 1..=4 {
        for obstacles in [0, 2] {
            for near in [Near::None, Near::W, Near::O] {
                // Swarm 0 stays put, so a near contact needs a second swarm to move.
                if near != Near::None && (k < 2 || (near == Near::O && obstacles == 0)) {
                    continue;
                }
                out.push(random_config(index, &mut r, k, obstacles, near, true));
                index += 1;
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Finite differences

/// A finite-difference derivative and a bound on its own error.
#[derive(Debug, Clone, Copy)]
struct Fd {
    value: f64,
    /// Truncation estimate + round-off bound at the chosen step.
    error: f64,
    h: f64,
}

/// Richardson-extrapolated central differences f'(0) on the steps h_m = h0/2^m:
/// D_m = (f(h_m) − f(−h_m))/(2h_m), R_m = (4·D_m − D_{m−1})/3 (truncation O(h⁴)). Each R_m comes
/// with an error bound computed from f alone, never from the closed form: the truncation
/// estimate |R_{m−1} − R_m| (15 times the error of R_m when that error is c·h⁴) plus the
/// round-off bound 1.5·δ/h_m for samples of L that carry an absolute error δ (the combination
/// amplifies δ by (4/h_m + 1/(2h_m))/3). The level with the smallest bound is returned.
fn derivative(f: impl Fn(f64) -> f64, h0: f64, delta: f64) -> Fd {
    let d: Vec<(f64, f64)> = (0..FD_LEVELS)
        .map(|m| {
            let h = h0 / f64::from(1u32 << m);
            ((f(h) - f(-h)) / (2.0 * h), h)
        })
        .collect();
    let r: Vec<f64> = (1..FD_LEVELS)
        .map(|m| (4.0 * d[m].0 - d[m - 1].0) / 3.0)
        .collect();
    (1..r.len())
        .map(|m| {
            let h = d[m + 1].1;
            Fd {
                value: r[m],
                error: (r[m - 1] - r[m]).abs() + 1.5 * delta / h,
                h,
            }
        })
        .min_by(|a, b| a.error.total_cmp(&b.error))
        .expect("FD_LEVELS ≥ 3")
}

/// First-order estimate of the absolute rounding error of one evaluation of L within `reach`
/// of `pos` (every coordinate moved by at most `reach`): Q, W, O = ½|d|² − ½c² lose
/// ε·(½|d|² + ½c²) to cancellation near contact, which 1/Q turns into a relative error
/// (½|d|² + ½c²)/Q; T_k and R_ki lose ε·|C − g|·(|C| + |g|) and ε·|p − C|·(|p| + |C|), with the
/// distances taken at their largest within `reach` (so that T_k = 0 at `pos` still counts);
/// the sums add ε·(number of terms)·L.
fn rounding_error(model: &Model, pos: &[SwarmPositions], reach: f64) -> f64 {
    let parts = naive(model, pos);
    let n_all = model.individual_count();
    let terms = (n_all * (n_all + model.obstacles.len()) + 1) as f64;
    let mut total = terms * parts.l.abs();
    for (k, sk) in model.swarms.iter().enumerate() {
        let g = sk.gains;
        let p = &pos[k];
        let n = p.len() as f64;
        let (cx, cy) = (p.xs.iter().sum::<f64>() / n, p.ys.iter().sum::<f64>() / n);
        let e = (cx - sk.target.x).hypot(cy - sk.target.y) + 2.0 * reach;
        let size = cx.abs().max(cy.abs()) + sk.target.x.abs().max(sk.target.y.abs());
        total += (g.alpha + parts.s[k]).abs() * 2.0 * e * size;
        let barrier = |w: f64, ax: f64, ay: f64, bx: f64, by: f64, c: f64| {
            let v = half_gap(ax, ay, bx, by, c);
            let d2 = (ax - bx).powi(2) + (ay - by).powi(2);
            (w / v).abs() * (0.5 * d2 + 0.5 * c * c) / v.abs()
        };
        let mut ds = 0.0;
        for i in 0..p.len() {
            let (x, y) = (p.xs[i], p.ys[i]);
            for j in 0..p.len() {
                if j != i {
                    ds += barrier(g.beta, x, y, p.xs[j], p.ys[j], 2.0 * sk.radius);
                }
            }
            for (l, q) in pos.iter().enumerate() {
                if l != k {
                    let c = sk.radius + model.swarms[l].radius;
                    for j in 0..q.len() {
                        ds += barrier(g.lambda, x, y, q.xs[j], q.ys[j], c);
                    }
                }
            }
            for ob in &model.obstacles {
                ds += barrier(g.eta, x, y, ob.center.x, ob.center.y, sk.radius + ob.radius);
            }
            let size = x.abs().max(y.abs()) + cx.abs().max(cy.abs());
            ds += g.gamma * 2.0 * ((x - cx).hypot(y - cy) + 4.0 * reach) * size;
        }
        total += parts.t[k] * ds;
    }
    total * f64::EPSILON
}

/// Largest first step: a power of two (so x ± h_m is exact in f64 — the step taken is the step
/// intended — unless x ± h_m crosses a power of two, see [`step_deviation`]), at most
/// `fraction` of `dist_gap` so every sample stays well inside D.
fn first_step(dist_gap: f64, fraction: f64) -> f64 {
    let h: f64 = (fraction * dist_gap).min(MAX_STEP);
    2f64.powi(h.log2().floor() as i32)
}

/// Largest |((x + s·u) − x) − s·u| over the steps s = ±h0/2^m of [`derivative`]: how far the
/// displacement actually taken is from the intended one (0 unless x + s·u crosses a power of
/// two and loses its last bit).
fn step_deviation(x: f64, u: f64, h0: f64) -> f64 {
    (0..FD_LEVELS)
        .flat_map(|m| {
            let s = h0 / f64::from(1u32 << m);
            [s, -s]
        })
        .map(|s| (((x + s * u) - x) - s * u).abs())
        .fold(0.0, f64::max)
}

fn max_abs(v: &[SwarmPositions]) -> f64 {
    v.iter()
        .flat_map(|p| p.xs.iter().chain(&p.ys))
        .fold(0.0, |m: f64, x| m.max(x.abs()))
}

fn quantiles(mut v: Vec<f64>) -> String {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
    format!(
        "median {:.1e}, 99% {:.1e}, max {:.1e}",
        q(0.5),
        q(0.99),
        q(1.0)
    )
}

// ---------------------------------------------------------------------------------------------
// Tests

#[test]
fn configuration_set_covers_what_it_claims() {
    let cs = configs();
    assert!(cs.len() >= 200, "{} configurations", cs.len());
    let count = |f: &dyn Fn(&Config) -> bool| cs.iter().filter(|c| f(c)).count();
    for k in 1..=4 {
        assert!(
            count(&|c| c.model.swarms.len() == k) >= 40,
            "too few with K = {k}"
        );
    }
    assert!(count(&|c| c.model.obstacles.is_empty()) >= 60);
    assert!(count(&|c| !c.model.obstacles.is_empty()) >= 120);
    assert!(count(&|c| c.model.swarms.iter().any(|s| s.count == 1)) >= 20);
    assert!(count(&|c| c.model.swarms.iter().any(|s| s.count >= 11)) >= 20);
    for near in [Near::Q, Near::W, Near::O] {
        let with: Vec<&Config> = cs.iter().filter(|c| c.near == near).collect();
        assert!(
            with.len() >= 25,
            "only {} configurations near {near:?}",
            with.len()
        );
        for c in with {
            let (_, v) = smallest_gaps(&c.model, &c.pos);
            assert!((2e-4..=3e-3).contains(&v), "{}: smallest gap {v}", c.label);
        }
    }
    let on_target: Vec<&Config> = cs.iter().filter(|c| c.on_target).collect();
    assert!(on_target.len() >= 10);
    for c in &on_target {
        let e = c.model.evaluate(&c.pos);
        assert_eq!(e.swarms[0].t, 0.0, "{}: T_0 must be exactly 0", c.label);
        assert_eq!(
            e.swarms[0].centroid, c.model.swarms[0].target,
            "{}",
            c.label
        );
    }
    // With one swarm on its target L = 0 whatever the shape (DESIGN §1: not positive definite).
    assert!(on_target.iter().any(|c| c.model.swarms.len() == 1));
    for c in on_target.iter().filter(|c| c.model.swarms.len() == 1) {
        assert_eq!(c.model.lyapunov(&c.pos), 0.0, "{}", c.label);
    }
    for c in &cs {
        let (dist_gap, v) = smallest_gaps(&c.model, &c.pos);
        assert!(dist_gap > 0.0 && v > 0.0, "{} is outside D", c.label);
        let e = c.model.evaluate(&c.pos);
        assert!(
            e.min_q > 0.0 && e.min_w > 0.0 && e.min_o > 0.0,
            "{}",
            c.label
        );
    }
}

#[test]
fn parts_match_a_naive_transcription_of_the_formulas() {
    let rel = |a: f64, b: f64| {
        if a == b {
            0.0
        } else {
            (a - b).abs() / a.abs().max(b.abs())
        }
    };
    let mut worst = (0.0f64, String::new());
    for c in configs() {
        let e = c.model.evaluate(&c.pos);
        let n = naive(&c.model, &c.pos);
        for k in 0..c.model.swarms.len() {
            for (what, got, want) in [("T", e.swarms[k].t, n.t[k]), ("S", e.swarms[k].s, n.s[k])] {
                let d = rel(got, want);
                assert!(
                    d <= PARTS_RTOL,
                    "{}: {what}_{k} = {got:e}, naive {want:e} (relative difference {d:e})",
                    c.label
                );
                if d > worst.0 {
                    worst = (d, format!("{what}_{k} in {}", c.label));
                }
            }
        }
        let d = rel(e.lyapunov, n.l);
        assert!(
            d <= PARTS_RTOL,
            "{}: L = {:e}, naive {:e} (relative difference {d:e})",
            c.label,
            e.lyapunov,
            n.l
        );
        assert_eq!(c.model.lyapunov(&c.pos), e.lyapunov, "{}", c.label);
        // The collision-set minima are what the formulas say too.
        let (_, v) = smallest_gaps(&c.model, &c.pos);
        let reported = e.min_q.min(e.min_w).min(e.min_o);
        assert!(
            rel(reported, v) <= 1e-12,
            "{}: min gap {reported:e} vs {v:e}",
            c.label
        );
        worst.0 = worst.0.max(d);
    }
    eprintln!(
        "worst relative difference of T, S, L from the naive formulas: {:e} ({})",
        worst.0, worst.1
    );
}

#[test]
fn gradient_matches_richardson_finite_differences() {
    let mut checked = 0usize;
    let mut failures = Vec::new();
    let mut errors = Vec::new();
    let mut allowances = Vec::new();
    for c in configs() {
        let e = c.model.evaluate(&c.pos);
        let (dist_gap, _) = smallest_gaps(&c.model, &c.pos);
        // Moving one coordinate by ≤ h changes every distance by ≤ h: x ± h stays in D.
        let h0 = first_step(dist_gap, 0.25);
        let gnorm = max_abs(&e.gradients);
        let delta = 2.0 * rounding_error(&c.model, &c.pos, h0);
        for k in 0..c.pos.len() {
            for i in 0..c.pos[k].len() {
                for axis in 0..2 {
                    let f = |s: f64| {
                        let mut p = c.pos.clone();
                        if axis == 0 {
                            p[k].xs[i] += s;
                        } else {
                            p[k].ys[i] += s;
                        }
                        c.model.lyapunov(&p)
                    };
                    let x = if axis == 0 {
                        c.pos[k].xs[i]
                    } else {
                        c.pos[k].ys[i]
                    };
                    // A displacement off by dev changes L by ≤ |∂L/∂x|·dev ≤ ‖∇L‖∞·dev.
                    let dev = step_deviation(x, 1.0, h0);
                    let fd = derivative(f, h0, delta + 2.0 * gnorm * dev);
                    let g = if axis == 0 {
                        e.gradients[k].xs[i]
                    } else {
                        e.gradients[k].ys[i]
                    };
                    // ‖∇L‖∞ = 0 only with every swarm on its target: then fd must be 0 within
                    // its own error.
                    let allowed = if gnorm > 0.0 {
                        (GRAD_RTOL * gnorm + fd.error).min(GRAD_CAP * gnorm)
                    } else {
                        fd.error
                    };
                    let err = (fd.value - g).abs();
                    if err > allowed {
                        failures.push(format!(
                            "{}: dL/d{}[{k}][{i}] closed form {g:e}, finite differences {:e}: \
                             |difference| {err:e} > {allowed:e} (‖∇L‖∞ {gnorm:e}, h {:e}, FD error bound {:e})",
                            c.label,
                            if axis == 0 { "x" } else { "y" },
                            fd.value,
                            fd.h,
                            fd.error,
                        ));
                    }
                    if gnorm > 0.0 {
                        errors.push(err / gnorm);
                        allowances.push(allowed / gnorm);
                    }
                    checked += 1;
                }
            }
        }
    }
    eprintln!("{checked} partial derivatives");
    eprintln!("|fd − g|/‖∇L‖∞: {}", quantiles(errors));
    eprintln!("allowed/‖∇L‖∞:  {}", quantiles(allowances));
    assert!(
        failures.is_empty(),
        "{} of {checked} partial derivatives out of tolerance, e.g.\n{}",
        failures.len(),
        failures[..failures.len().min(8)].join("\n")
    );
}

#[test]
fn lyapunov_derivative_along_the_controller_is_minus_the_weighted_speed_sum() {
    let mut failures = Vec::new();
    let mut errors = Vec::new();
    let mut allowances = Vec::new();
    let mut checked = 0;
    let mut direction_gap = 0.0f64;
    for c in configs() {
        let e = c.model.evaluate(&c.pos);
        // L̇ predicted by eq. (13): −Σ(vx²/μ + vy²/φ).
        let predicted: f64 = -e
            .velocities
            .iter()
            .zip(&c.model.swarms)
            .map(|(v, sp)| {
                v.xs.iter().map(|vx| vx * vx / sp.gains.mu).sum::<f64>()
                    + v.ys.iter().map(|vy| vy * vy / sp.gains.phi).sum::<f64>()
            })
            .sum::<f64>();
        let vnorm = max_abs(&e.velocities);
        if vnorm == 0.0 {
            // Only when every swarm is on its target (K = 1, on target): L̇ = 0 = prediction.
            assert!(
                c.on_target && c.model.swarms.len() == 1,
                "{}: zero velocity field",
                c.label
            );
            continue;
        }
        assert!(
            predicted < 0.0,
            "{}: L̇ = {predicted:e} must be negative off the targets",
            c.label
        );
        // Direction u = v/‖v‖∞ rounded to multiples of 2^-26, so that s·u is exact for the
        // power-of-two steps s, and x + s·u is exact too whenever s ≥ 2^-21 (|x| < 64); any
        // displacement that is not exact is accounted for below (`slip`). Along w = ‖v‖∞·u the
        // controller predicts ∇L·w = −Σ(vx·wx/μ + vy·wy/φ), within ≤ 2^-27·‖v‖∞·Σ(|vx|/μ +
        // |vy|/φ) of −Σ(v²/μ + w²/φ) (checked; it is ~1e-7 relative at most).
        let scale = 2f64.powi(26);
        let grid = |a: f64| (a / vnorm * scale).round() / scale;
        let u: Vec<SwarmPositions> = e
            .velocities
            .iter()
            .map(|v| SwarmPositions {
                xs: v.xs.iter().map(|&a| grid(a)).collect(),
                ys: v.ys.iter().map(|&a| grid(a)).collect(),
            })
            .collect();
        let along: f64 = -e
            .velocities
            .iter()
            .zip(&u)
            .zip(&c.model.swarms)
            .map(|((v, u), sp)| {
                let x: f64 = v.xs.iter().zip(&u.xs).map(|(a, b)| a * b * vnorm).sum();
                let y: f64 = v.ys.iter().zip(&u.ys).map(|(a, b)| a * b * vnorm).sum();
                x / sp.gains.mu + y / sp.gains.phi
            })
            .sum::<f64>();
        let weight: f64 = e
            .velocities
            .iter()
            .zip(&c.model.swarms)
            .map(|(v, sp)| {
                v.xs.iter().map(|a| a.abs() / sp.gains.mu).sum::<f64>()
                    + v.ys.iter().map(|a| a.abs() / sp.gains.phi).sum::<f64>()
            })
            .sum();
        let gap = (along - predicted).abs();
        let gap_bound = 1.01 * 0.5 / scale * vnorm * weight + 1e-14 * predicted.abs();
        assert!(gap <= gap_bound, "{}: {gap:e} > {gap_bound:e}", c.label);
        direction_gap = direction_gap.max(gap / predicted.abs());
        // Each individual moves ≤ √2·s, a distance by ≤ 2√2·s < 3s.
        let (dist_gap, _) = smallest_gaps(&c.model, &c.pos);
        let h0 = first_step(dist_gap, 0.25 / 3.0);
        let f = |s: f64| {
            let mut p = c.pos.clone();
            for (pk, uk) in p.iter_mut().zip(&u) {
                for (x, du) in pk.xs.iter_mut().zip(&uk.xs) {
                    *x += s * du;
                }
                for (y, du) in pk.ys.iter_mut().zip(&uk.ys) {
                    *y += s * du;
                }
            }
            c.model.lyapunov(&p)
        };
        // Displacements off by dev_i change L by ≤ Σ|∂L/∂x_i|·dev_i (0 almost always).
        let slip: f64 = c
            .pos
            .iter()
            .zip(&u)
            .zip(&e.gradients)
            .flat_map(|((p, u), g)| {
                let xs = p.xs.iter().zip(&u.xs).zip(&g.xs);
                xs.chain(p.ys.iter().zip(&u.ys).zip(&g.ys))
            })
            .map(|((&x, &du), g)| g.abs() * step_deviation(x, du, h0))
            .sum();
        let fd = derivative(f, h0, 2.0 * (rounding_error(&c.model, &c.pos, h0) + slip));
        let measured = fd.value * vnorm;
        let allowed = (FLOW_RTOL * along.abs() + fd.error * vnorm).min(FLOW_CAP * along.abs());
        let err = (measured - along).abs();
        if err > allowed {
            failures.push(format!(
                "{}: dL/dt along the controller by finite differences {measured:e}, \
                 −Σ(vx·wx/μ + vy·wy/φ) = {along:e} (−Σ(v²/μ + w²/φ) = {predicted:e}): \
                 |difference| {err:e} > {allowed:e} (h {:e})",
                c.label, fd.h
            ));
        }
        errors.push(err / along.abs());
        allowances.push(allowed / along.abs());
        checked += 1;
    }
    eprintln!(
        "{checked} configurations; −Σ(v·w/μ) vs −Σ(v²/μ): relative difference ≤ {direction_gap:.1e}"
    );
    eprintln!("|fd − L̇|/|L̇|: {}", quantiles(errors));
    eprintln!("allowed/|L̇|:   {}", quantiles(allowances));
    assert!(
        failures.is_empty(),
        "{} of {checked} configurations out of tolerance, e.g.\n{}",
        failures.len(),
        failures[..failures.len().min(8)].join("\n")
    );
}
