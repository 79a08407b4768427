//! The LbCS model of DESIGN §1: K swarms, M disk obstacles, the Lyapunov function
//! L = Σ_k T_k (α_k + S_k) and its closed-form gradient.
//!
//! The per-swarm evaluation [`Model::eval_swarm`] is the single source of every number the
//! processes exchange: an agent calls it for its own swarm (in its two parts,
//! [`Model::eval_own`] before the other swarms' states are in and [`Model::finish_swarm`]
//! after), `reference` calls it for every swarm, the monitor calls it to check what it logs.
//! Because all of them run this one function on the same f64 inputs, a distributed run is
//! bit-identical to the reference.
//!
//! Positions are kept as structure-of-arrays ([`SwarmPositions`]) so the pair loops vectorise;
//! the public API also speaks nalgebra vectors.

use crate::split::Split;
use nalgebra::{Point2, Vector2};

use lanes::{Isa, LANES};

/// Per-swarm gains of eq. (10) and (13).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    pub alpha: f64,
    pub beta: f64,
    pub gamma: f64,
    pub lambda: f64,
    pub eta: f64,
    pub mu: f64,
    pub phi: f64,
}

impl Gains {
    /// The gains of the paper (section V).
    pub const PAPER: Gains = Gains {
        alpha: 50.0,
        beta: 10.0,
        gamma: 0.1,
        lambda: 10.0,
        eta: 10.0,
        mu: 0.001,
        phi: 0.001,
    };
}

/// What the model needs to know about one swarm.
#[derive(Debug, Clone, PartialEq)]
pub struct SwarmParams {
    pub count: usize,
    pub radius: f64,
    pub target: Vector2<f64>,
    pub target_radius: f64,
    pub gains: Gains,
}

/// A stationary disk obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    pub center: Vector2<f64>,
    pub radius: f64,
}

/// Positions (or velocities, or gradients) of one swarm, as two coordinate arrays.
#[derive(Debug, Default, PartialEq)]
pub struct SwarmPositions {
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
}

/// By hand for `clone_from`, which the derive leaves to allocate: copying into buffers that
/// are already there is how the monitor keeps a step's copies.
impl Clone for SwarmPositions {
    fn clone(&self) -> Self {
        SwarmPositions {
            xs: self.xs.clone(),
            ys: self.ys.clone(),
        }
    }

    fn clone_from(&mut self, source: &Self) {
        self.xs.clone_from(&source.xs);
        self.ys.clone_from(&source.ys);
    }
}

impl SwarmPositions {
    pub fn zeros(n: usize) -> Self {
        SwarmPositions {
            xs: vec![0.0; n],
            ys: vec![0.0; n],
        }
    }

    pub fn from_points(points: &[Point2<f64>]) -> Self {
        SwarmPositions {
            xs: points.iter().map(|p| p.x).collect(),
            ys: points.iter().map(|p| p.y).collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.xs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xs.is_empty()
    }

    pub fn point(&self, i: usize) -> Point2<f64> {
        Point2::new(self.xs[i], self.ys[i])
    }

    pub fn vector(&self, i: usize) -> Vector2<f64> {
        Vector2::new(self.xs[i], self.ys[i])
    }

    pub fn points(&self) -> impl Iterator<Item = Point2<f64>> + '_ {
        self.xs
            .iter()
            .zip(&self.ys)
            .map(|(&x, &y)| Point2::new(x, y))
    }

    pub fn vectors(&self) -> impl Iterator<Item = Vector2<f64>> + '_ {
        self.xs
            .iter()
            .zip(&self.ys)
            .map(|(&x, &y)| Vector2::new(x, y))
    }

    pub fn all_finite(&self) -> bool {
        self.xs.iter().chain(&self.ys).all(|v| v.is_finite())
    }
}

/// Centroid and target attraction of one swarm: cheap, O(n), needed by every peer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwarmCentre {
    pub centroid: Vector2<f64>,
    /// T_k = ½ |C_k − g_k|².
    pub t: f64,
}

/// Result of evaluating one swarm at a configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwarmEval {
    pub centroid: Vector2<f64>,
    pub t: f64,
    pub s: f64,
    /// Smallest Q within the swarm (+∞ with one individual).
    pub min_q: f64,
    /// Smallest W between this swarm and any other (+∞ with one swarm).
    pub min_w: f64,
    /// Smallest O between this swarm and any obstacle (+∞ without obstacles).
    pub min_o: f64,
    /// The same three minima as lengths: the smallest gap between disk edges within the
    /// swarm, to any other swarm's disks and to any obstacle (negative when disks overlap).
    /// Q, W and O order pairs by the gap only for one sum of radii, so these are taken per
    /// other swarm and per obstacle before the minimum.
    pub gap_q: f64,
    pub gap_w: f64,
    pub gap_o: f64,
}

/// The gap between two disk edges, |p − q| − rsum, from the half gap ½(|p − q|² − rsum²)
/// (+∞ stays +∞; NaN stays NaN).
pub fn edge_gap(half_gap: f64, rsum: f64) -> f64 {
    let d2 = 2.0 * half_gap + rsum * rsum;
    if d2.is_nan() {
        f64::NAN
    } else {
        d2.max(0.0).sqrt() - rsum
    }
}

/// The whole configuration evaluated: what `eval`, the monitor and the reference log.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub lyapunov: f64,
    pub min_q: f64,
    pub min_w: f64,
    pub min_o: f64,
    /// Smallest edge gaps (see [`SwarmEval::gap_q`]).
    pub gap_q: f64,
    pub gap_w: f64,
    pub gap_o: f64,
    pub swarms: Vec<SwarmEval>,
    pub gradients: Vec<SwarmPositions>,
    pub velocities: Vec<SwarmPositions>,
}

impl Evaluation {
    /// Largest speed |v| over all individuals.
    pub fn max_speed(&self) -> f64 {
        self.velocities
            .iter()
            .flat_map(|v| v.xs.iter().zip(&v.ys))
            .map(|(vx, vy)| vx.hypot(*vy))
            .fold(0.0, f64::max)
    }
}

/// One pair (or individual–obstacle) whose collision-set value is ≤ 0.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Contact {
    /// "Q" (same swarm), "W" (two swarms) or "O" (obstacle).
    pub set: &'static str,
    pub swarm_a: usize,
    pub id_a: usize,
    /// Swarm index of the second individual, or the obstacle index for "O".
    pub swarm_b: usize,
    pub id_b: usize,
    pub value: f64,
}

/// What [`Model::eval_own`] found for [`Model::finish_swarm`]: the swarm's centre and its
/// intra-swarm sum and minimum (its gradient share is in the caller's buffer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OwnPart {
    centre: SwarmCentre,
    inv_q_sum: f64,
    min_q: f64,
}

/// Calls `$with(isa, args…)` on the widest instruction set the CPU has, through its
/// `#[target_feature]` variants from `isa_variants!`.
macro_rules! on_widest_isa {
    ($self:ident, $with:ident, $avx512:ident, $avx:ident; $($arg:expr),* $(,)?) => {{
        #[cfg(target_arch = "x86_64")]
        {
            use lanes::x86::{Avx, Avx512, Sse2};
            if let Some(isa) = Avx512::detect() {
                // SAFETY: an `Avx512` token exists only on a CPU with AVX-512F.
                return unsafe { $self.$avx512(isa, $($arg),*) };
            }
            if let Some(isa) = Avx::detect() {
                // SAFETY: an `Avx` token exists only on a CPU with AVX.
                return unsafe { $self.$avx(isa, $($arg),*) };
            }
            $self.$with(Sse2, $($arg),*)
        }
        #[cfg(not(target_arch = "x86_64"))]
        $self.$with(lanes::scalar::Scalar, $($arg),*)
    }};
}

/// `$with` compiled with AVX-512F and with AVX enabled, so that the lane operations inline
/// as zmm or ymm instructions (a function without the feature could not inline them).
macro_rules! isa_variants {
    ($with:ident, $avx512:ident, $avx:ident, ($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        fn $avx512(&self, isa: lanes::x86::Avx512, $($arg: $ty),*) -> $ret {
            self.$with(isa, $($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx")]
        fn $avx(&self, isa: lanes::x86::Avx, $($arg: $ty),*) -> $ret {
            self.$with(isa, $($arg),*)
        }
    };
}

/// The model: swarm parameters and obstacles; evaluation needs only positions.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    pub swarms: Vec<SwarmParams>,
    pub obstacles: Vec<Obstacle>,
}

impl Model {
    pub fn new(swarms: Vec<SwarmParams>, obstacles: Vec<Obstacle>) -> Self {
        Model { swarms, obstacles }
    }

    pub fn swarm_count(&self) -> usize {
        self.swarms.len()
    }

    pub fn individual_count(&self) -> usize {
        self.swarms.iter().map(|s| s.count).sum()
    }

    /// C_k and T_k of one swarm (eq. 2 and 7). The sum runs in index order so every process
    /// gets the same bits.
    pub fn centre(&self, k: usize, pos: &SwarmPositions) -> SwarmCentre {
        let n = pos.len() as f64;
        let cx = pos.xs.iter().sum::<f64>() / n;
        let cy = pos.ys.iter().sum::<f64>() / n;
        let g = self.swarms[k].target;
        let (ex, ey) = (cx - g.x, cy - g.y);
        SwarmCentre {
            centroid: Vector2::new(cx, cy),
            t: 0.5 * (ex * ex + ey * ey),
        }
    }

    pub fn centres(&self, all: &[SwarmPositions]) -> Vec<SwarmCentre> {
        all.iter()
            .enumerate()
            .map(|(k, p)| self.centre(k, p))
            .collect()
    }

    /// Evaluates swarm `p`: writes ∂L/∂p_pm for each of its individuals into `grad` and
    /// returns S_p, T_p and the smallest collision-set values it saw.
    ///
    /// `centres` must hold [`Model::centre`] of every swarm at `all`.
    ///
    /// The widest instruction set the CPU has is picked at run time; every choice gives the
    /// same bits (see the private `lanes` module), so processes on different x86-64 CPUs
    /// agree exactly.
    ///
    /// It is [`Model::eval_own`] followed by [`Model::finish_swarm`]; an agent calls the two
    /// apart, so that the first overlaps the exchange of the other swarms' states.
    pub fn eval_swarm(
        &self,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        let own = self.eval_own(p, &all[p], centres[p], grad);
        self.finish_swarm(p, all, centres, own, grad)
    }

    /// The part of [`Model::eval_swarm`] that needs swarm `p`'s own positions only: its
    /// intra-swarm pairs (about a third of the work with two swarms of equal size), written
    /// into `grad`. `centre` must be [`Model::centre`] of `p` at `pos`.
    pub fn eval_own(
        &self,
        p: usize,
        pos: &SwarmPositions,
        centre: SwarmCentre,
        grad: &mut SwarmPositions,
    ) -> OwnPart {
        on_widest_isa!(self, eval_own_with, eval_own_avx512, eval_own_avx; p, pos, centre, grad)
    }

    /// The rest of [`Model::eval_swarm`], after [`Model::eval_own`] of the same `p` at
    /// `all[p]` into the same `grad`: the pairs with the other swarms, the obstacles and the
    /// target and cohesion terms, in the order `eval_swarm` adds them, so the two calls give
    /// its bits exactly. `centres` must hold [`Model::centre`] of every swarm at `all`.
    pub fn finish_swarm(
        &self,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        own: OwnPart,
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        on_widest_isa!(
            self,
            finish_swarm_with,
            finish_swarm_avx512,
            finish_swarm_avx;
            p,
            all,
            centres,
            own,
            grad
        )
    }

    isa_variants!(
        eval_own_with,
        eval_own_avx512,
        eval_own_avx,
        (p: usize, pos: &SwarmPositions, centre: SwarmCentre, grad: &mut SwarmPositions) -> OwnPart
    );

    isa_variants!(
        finish_swarm_with,
        finish_swarm_avx512,
        finish_swarm_avx,
        (
            p: usize,
            all: &[SwarmPositions],
            centres: &[SwarmCentre],
            own: OwnPart,
            grad: &mut SwarmPositions
        ) -> SwarmEval
    );

    /// Both parts on the lanes of `isa` (the tests compare every instruction set with it).
    #[cfg(test)]
    fn eval_swarm_with<I: Isa>(
        &self,
        isa: I,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        let own = self.eval_own_with(isa, p, &all[p], centres[p], grad);
        self.finish_swarm_with(isa, p, all, centres, own, grad)
    }

    /// [`Model::eval_own`] on the lanes of `isa`. Everything outside the pair loops is scalar
    /// code in a fixed order; Rust never contracts `a * b + c` into an FMA nor reassociates
    /// float sums, so it compiles to the same operations in every build.
    #[inline(always)]
    fn eval_own_with<I: Isa>(
        &self,
        isa: I,
        p: usize,
        pos: &SwarmPositions,
        centre: SwarmCentre,
        grad: &mut SwarmPositions,
    ) -> OwnPart {
        let sp = &self.swarms[p];
        let g = sp.gains;
        let n = pos.len();
        let t_p = centre.t;
        grad.xs.clear();
        grad.xs.resize(n, 0.0);
        grad.ys.clear();
        grad.ys.resize(n, 0.0);

        // Intra-swarm pairs, each unordered pair once: Σ_{j≠m} (p_m − p_j)/Q² into grad.
        let half_contact_intra = 2.0 * sp.radius * sp.radius;
        let (inv_q_sum, min_q) = intra_pairs(
            isa,
            &pos.xs,
            &pos.ys,
            half_contact_intra,
            &mut grad.xs,
            &mut grad.ys,
        );
        let intra_coef = 2.0 * g.beta * t_p;
        for v in grad.xs.iter_mut().chain(grad.ys.iter_mut()) {
            *v *= -intra_coef;
        }
        OwnPart {
            centre,
            inv_q_sum,
            min_q,
        }
    }

    /// [`Model::finish_swarm`] on the lanes of `isa` (scalar code in a fixed order outside
    /// the pair loops, as in [`Model::eval_own_with`]).
    #[inline(always)]
    fn finish_swarm_with<I: Isa>(
        &self,
        isa: I,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        own: OwnPart,
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        let sp = &self.swarms[p];
        let g = sp.gains;
        let pos = &all[p];
        let n = pos.len();
        assert!(
            grad.len() == n,
            "finish_swarm needs eval_own of the same swarm first"
        );
        let OwnPart {
            centre,
            inv_q_sum,
            min_q,
        } = own;
        let t_p = centre.t;

        let (inv_w_sum, min_w, gap_w) = self.inter_swarm_pairs(isa, p, all, centres, t_p, grad);
        let (inv_o_sum, min_o, gap_o) = self.obstacle_terms(p, pos, t_p, grad);
        let c = centre.centroid;
        let r_sum = cohesion_sum(pos, c);

        let s_p =
            2.0 * g.beta * inv_q_sum + g.lambda * inv_w_sum + g.eta * inv_o_sum + g.gamma * r_sum;

        let target_coef = (g.alpha + s_p) / n as f64;
        let tx = target_coef * (c.x - sp.target.x);
        let ty = target_coef * (c.y - sp.target.y);
        let cohesion_coef = g.gamma * t_p;
        for i in 0..n {
            grad.xs[i] += tx + cohesion_coef * (pos.xs[i] - c.x);
            grad.ys[i] += ty + cohesion_coef * (pos.ys[i] - c.y);
        }

        SwarmEval {
            centroid: c,
            t: t_p,
            s: s_p,
            min_q,
            min_w,
            min_o,
            gap_q: edge_gap(min_q, 2.0 * sp.radius),
            gap_w,
            gap_o,
        }
    }

    /// Inter-swarm pairs, from swarm `p`'s side: the weight λ_p T_p + λ_l T_l. Returns
    /// Σ 1/W, min W and the smallest edge gap; adds the gradient terms into `grad`.
    #[inline(always)]
    fn inter_swarm_pairs<I: Isa>(
        &self,
        isa: I,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        t_p: f64,
        grad: &mut SwarmPositions,
    ) -> (f64, f64, f64) {
        let sp = &self.swarms[p];
        let g = sp.gains;
        let pos = &all[p];
        let mut inv_w_sum = 0.0;
        let mut min_w = f64::INFINITY;
        let mut gap_w = f64::INFINITY;
        for (l, other) in all.iter().enumerate() {
            if l == p {
                continue;
            }
            let rsum = sp.radius + self.swarms[l].radius;
            let half_contact = 0.5 * rsum * rsum;
            let coef = g.lambda * t_p + self.swarms[l].gains.lambda * centres[l].t;
            let (s, m) = cross_pairs(
                isa,
                &pos.xs,
                &pos.ys,
                &other.xs,
                &other.ys,
                half_contact,
                coef,
                &mut grad.xs,
                &mut grad.ys,
            );
            inv_w_sum += s;
            min_w = min_w.min(m);
            gap_w = min_nan_blind(gap_w, edge_gap(m, rsum));
        }
        (inv_w_sum, min_w, gap_w)
    }

    /// Obstacles (few, so a plain loop): Σ 1/O, min O and the smallest edge gap of swarm `p`;
    /// adds the gradient terms into `grad`.
    #[inline(always)]
    fn obstacle_terms(
        &self,
        p: usize,
        pos: &SwarmPositions,
        t_p: f64,
        grad: &mut SwarmPositions,
    ) -> (f64, f64, f64) {
        let sp = &self.swarms[p];
        let n = pos.len();
        let mut inv_o_sum = 0.0;
        let mut min_o = f64::INFINITY;
        let mut gap_o = f64::INFINITY;
        let obstacle_coef = sp.gains.eta * t_p;
        for ob in &self.obstacles {
            let rsum = sp.radius + ob.radius;
            let half_contact = 0.5 * rsum * rsum;
            let mut min_this = f64::INFINITY;
            for i in 0..n {
                let dx = pos.xs[i] - ob.center.x;
                let dy = pos.ys[i] - ob.center.y;
                let o = 0.5 * (dx * dx + dy * dy) - half_contact;
                let inv = 1.0 / o;
                inv_o_sum += inv;
                min_this = min_this.min(o);
                let f = obstacle_coef * (inv * inv);
                grad.xs[i] -= f * dx;
                grad.ys[i] -= f * dy;
            }
            min_o = min_o.min(min_this);
            gap_o = min_nan_blind(gap_o, edge_gap(min_this, rsum));
        }
        (inv_o_sum, min_o, gap_o)
    }

    /// Controller of eq. (13): v = −μ ∂L/∂x, w = −φ ∂L/∂y, in place.
    pub fn gradient_to_velocity(&self, p: usize, grad: &SwarmPositions, vel: &mut SwarmPositions) {
        let g = self.swarms[p].gains;
        vel.xs.clear();
        vel.xs.extend(grad.xs.iter().map(|gx| -g.mu * gx));
        vel.ys.clear();
        vel.ys.extend(grad.ys.iter().map(|gy| -g.phi * gy));
    }

    /// Evaluates every swarm: L, the collision-set minima, gradients and velocities.
    pub fn evaluate(&self, all: &[SwarmPositions]) -> Evaluation {
        self.evaluate_split(all, Split::NONE)
    }

    /// [`Model::evaluate`] with the swarms shared among the threads of `split`, with the
    /// same bits: each swarm's part is computed alone from the same centres, and the parts
    /// are folded in swarm order.
    pub fn evaluate_split(&self, all: &[SwarmPositions], split: Split) -> Evaluation {
        let centres = self.centres(all);
        let part = |swarms: std::ops::Range<usize>| {
            let mut out = Vec::with_capacity(swarms.len());
            for p in swarms {
                let mut grad = SwarmPositions::default();
                let mut vel = SwarmPositions::default();
                let eval = self.eval_swarm(p, all, &centres, &mut grad);
                self.gradient_to_velocity(p, &grad, &mut vel);
                out.push((eval, grad, vel));
            }
            out
        };
        let parts = split.map(all.len(), |p| all[p].len(), part);
        let mut swarms = Vec::with_capacity(all.len());
        let mut gradients = Vec::with_capacity(all.len());
        let mut velocities = Vec::with_capacity(all.len());
        for (eval, grad, vel) in parts.into_iter().flatten() {
            swarms.push(eval);
            gradients.push(grad);
            velocities.push(vel);
        }
        self.evaluation_of(swarms, gradients, velocities)
    }

    /// The whole configuration from its swarms' parts: L by [`lyapunov_from_parts`] and the
    /// minima folded in swarm order, as [`Model::evaluate`] does; the monitor folds the parts
    /// it checked the same way, for the same bits.
    pub fn evaluation_of(
        &self,
        swarms: Vec<SwarmEval>,
        gradients: Vec<SwarmPositions>,
        velocities: Vec<SwarmPositions>,
    ) -> Evaluation {
        let fold = |f: fn(&SwarmEval) -> f64| swarms.iter().map(f).fold(f64::INFINITY, f64::min);
        Evaluation {
            lyapunov: lyapunov_from_parts(&self.swarms, &swarms),
            min_q: fold(|s| s.min_q),
            min_w: fold(|s| s.min_w),
            min_o: fold(|s| s.min_o),
            gap_q: fold(|s| s.gap_q),
            gap_w: fold(|s| s.gap_w),
            gap_o: fold(|s| s.gap_o),
            swarms,
            gradients,
            velocities,
        }
    }

    /// L alone (used by the finite-difference tests and cheap checks).
    pub fn lyapunov(&self, all: &[SwarmPositions]) -> f64 {
        self.evaluate(all).lyapunov
    }

    /// Every pair or individual–obstacle with Q, W or O ≤ 0 (or not finite). A slow scan, run
    /// only after a minimum said there is something to report.
    pub fn contacts(&self, all: &[SwarmPositions]) -> Vec<Contact> {
        let mut out = Vec::new();
        let bad = |v: f64| v <= 0.0 || !v.is_finite();
        for (k, a) in all.iter().enumerate() {
            let rk = self.swarms[k].radius;
            for i in 0..a.len() {
                for j in i + 1..a.len() {
                    let v = half_gap(a.point(i), a.point(j), 2.0 * rk);
                    if bad(v) {
                        out.push(Contact {
                            set: "Q",
                            swarm_a: k,
                            id_a: i,
                            swarm_b: k,
                            id_b: j,
                            value: v,
                        });
                    }
                }
                for (l, b) in all.iter().enumerate().skip(k + 1) {
                    let rsum = rk + self.swarms[l].radius;
                    for j in 0..b.len() {
                        let v = half_gap(a.point(i), b.point(j), rsum);
                        if bad(v) {
                            out.push(Contact {
                                set: "W",
                                swarm_a: k,
                                id_a: i,
                                swarm_b: l,
                                id_b: j,
                                value: v,
                            });
                        }
                    }
                }
                for (o, ob) in self.obstacles.iter().enumerate() {
                    let v = half_gap(a.point(i), Point2::from(ob.center), rk + ob.radius);
                    if bad(v) {
                        out.push(Contact {
                            set: "O",
                            swarm_a: k,
                            id_a: i,
                            swarm_b: o,
                            id_b: 0,
                            value: v,
                        });
                    }
                }
            }
        }
        out
    }

    /// True when centroid k lies within its target disk.
    pub fn arrived(&self, k: usize, centroid: Vector2<f64>) -> bool {
        (centroid - self.swarms[k].target).norm() <= self.swarms[k].target_radius
    }
}

/// L = Σ_k T_k (α_k + S_k), summed in swarm order.
pub fn lyapunov_from_parts(params: &[SwarmParams], evals: &[SwarmEval]) -> f64 {
    params
        .iter()
        .zip(evals)
        .map(|(sp, e)| e.t * (sp.gains.alpha + e.s))
        .sum()
}

/// ½(|a − b|² − contact²): the form of Q, W and O.
pub fn half_gap(a: Point2<f64>, b: Point2<f64>, contact: f64) -> f64 {
    let dx = a.x - b.x;
    let dy = a.y - b.y;
    0.5 * (dx * dx + dy * dy) - 0.5 * contact * contact
}

/// Sum of lanes in a fixed order, so every build and every process adds the same way.
#[inline(always)]
fn lane_sum(a: &[f64; LANES]) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

#[inline(always)]
fn lane_min(a: &[f64; LANES]) -> f64 {
    a.iter().copied().fold(f64::INFINITY, min_nan_blind)
}

/// Cohesion Σ_i R_pi of a swarm around its centroid `c`.
#[inline(always)]
fn cohesion_sum(pos: &SwarmPositions, c: Vector2<f64>) -> f64 {
    let mut r_sum = 0.0;
    for i in 0..pos.len() {
        let dx = pos.xs[i] - c.x;
        let dy = pos.ys[i] - c.y;
        r_sum += 0.5 * (dx * dx + dy * dy);
    }
    r_sum
}

/// `min` as one compare-and-select (`b < a ? b : a`, what x86 `MINPD b, a` does), so it
/// vectorises and every build agrees even on signed zeros. A NaN never wins; NaN is caught by
/// the finiteness checks, not by the minimum.
#[inline(always)]
fn min_nan_blind(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// What one pair (i, j) contributes, for eight pairs at once: with d = p_i − p_j,
/// q = ½|d|² − h (Q or W), inv = 1/q and inv²·d. One division per pair; the square comes
/// from a multiplication.
struct PairTerms<I: Isa> {
    q: I::V,
    inv: I::V,
    gx: I::V,
    gy: I::V,
}

#[inline(always)]
fn pair_terms<I: Isa>(isa: I, xi: I::V, yi: I::V, xj: I::V, yj: I::V, h: I::V) -> PairTerms<I> {
    let dx = xi - xj;
    let dy = yi - yj;
    let q = isa.splat(0.5) * (dx * dx + dy * dy) - h;
    let inv = isa.splat(1.0) / q;
    let inv2 = inv * inv;
    PairTerms {
        q,
        inv,
        gx: inv2 * dx,
        gy: inv2 * dy,
    }
}

/// One row's running sums over its partners, per lane: counting the row's partners from 0,
/// lane l holds partners l, l + 8, l + 16, … added in that order. The lanes are folded by [`lane_sum`] and
/// [`lane_min`] at the end of the row.
struct RowSums<I: Isa> {
    gx: I::V,
    gy: I::V,
    inv: I::V,
    min: I::V,
}

impl<I: Isa> RowSums<I> {
    #[inline(always)]
    fn new(isa: I) -> Self {
        RowSums {
            gx: isa.splat(0.0),
            gy: isa.splat(0.0),
            inv: isa.splat(0.0),
            min: isa.splat(f64::INFINITY),
        }
    }

    #[inline(always)]
    fn add(&mut self, isa: I, t: &PairTerms<I>) {
        self.gx = self.gx + t.gx;
        self.gy = self.gy + t.gy;
        self.inv = self.inv + t.inv;
        self.min = isa.min(self.min, t.q);
    }

    /// [`RowSums::add`] on the lanes of `m` only: the last, partial group of a row.
    #[inline(always)]
    fn add_masked(&mut self, isa: I, m: I::Mask, t: &PairTerms<I>) {
        self.gx = isa.select(m, self.gx + t.gx, self.gx);
        self.gy = isa.select(m, self.gy + t.gy, self.gy);
        self.inv = isa.select(m, self.inv + t.inv, self.inv);
        self.min = isa.select(m, isa.min(self.min, t.q), self.min);
    }

    /// (Σ gx, Σ gy, Σ inv, min q) of the row.
    #[inline(always)]
    fn fold(&self, isa: I) -> (f64, f64, f64, f64) {
        (
            lane_sum(&isa.to_array(self.gx)),
            lane_sum(&isa.to_array(self.gy)),
            lane_sum(&isa.to_array(self.inv)),
            lane_min(&isa.to_array(self.min)),
        )
    }
}

/// For every unordered pair i < j of one swarm: accumulates (p_i − p_j)/Q² into (fx_i, fy_i)
/// and subtracts it from (fx_j, fy_j). Returns (Σ 1/Q over unordered pairs, min Q).
///
/// Pair symmetry halves the divisions, which bound this loop: Q_ij = Q_ji and the term of
/// (j, i) is minus the term of (i, j), exactly (negating d is exact and |d|² is the same).
/// Row i runs over j = i+1.. in groups of eight; the partial last group is masked, so a
/// short row costs one vector step, not up to seven scalar ones. The column updates of
/// fx_j run in row order i = 0, 1, …, one lane per j, so their order does not depend on
/// the register width either.
#[inline(always)]
fn intra_pairs<I: Isa>(
    isa: I,
    xs: &[f64],
    ys: &[f64],
    half_contact: f64,
    fx: &mut [f64],
    fy: &mut [f64],
) -> (f64, f64) {
    let n = xs.len();
    assert!(ys.len() == n && fx.len() == n && fy.len() == n);
    let h = isa.splat(half_contact);
    let mut inv_sum = 0.0;
    let mut min_q = f64::INFINITY;
    for i in 0..n {
        let (xi, yi) = (xs[i], ys[i]);
        let (vxi, vyi) = (isa.splat(xi), isa.splat(yi));
        let (fx_head, fx_tail) = fx.split_at_mut(i + 1);
        let (fy_head, fy_tail) = fy.split_at_mut(i + 1);
        let (xc, xr) = xs[i + 1..].as_chunks::<LANES>();
        let (yc, yr) = ys[i + 1..].as_chunks::<LANES>();
        let (fxc, fxr) = fx_tail.as_chunks_mut::<LANES>();
        let (fyc, fyr) = fy_tail.as_chunks_mut::<LANES>();
        let mut row = RowSums::new(isa);
        for (((xj, yj), fxj), fyj) in xc.iter().zip(yc).zip(fxc).zip(fyc) {
            let t = pair_terms(isa, vxi, vyi, isa.load(xj), isa.load(yj), h);
            row.add(isa, &t);
            isa.store(isa.load(fxj) - t.gx, fxj);
            isa.store(isa.load(fyj) - t.gy, fyj);
        }
        if !xr.is_empty() {
            // The padding lanes hold p_i itself: a finite q = −h, computed and discarded.
            let m = isa.first(xr.len());
            let (xj, yj) = (isa.load_partial(xr, xi), isa.load_partial(yr, yi));
            let t = pair_terms(isa, vxi, vyi, xj, yj, h);
            row.add_masked(isa, m, &t);
            isa.store_partial(isa.load_partial(fxr, 0.0) - t.gx, fxr);
            isa.store_partial(isa.load_partial(fyr, 0.0) - t.gy, fyr);
        }
        let (gx, gy, inv, min) = row.fold(isa);
        fx_head[i] += gx;
        fy_head[i] += gy;
        inv_sum += inv;
        min_q = min_nan_blind(min_q, min);
    }
    (inv_sum, min_q)
}

/// For every i of swarm a and j of swarm b: adds −coef Σ_j (p_i − p_j)/W² to (fx_i, fy_i).
/// Returns (Σ 1/W, min W).
///
/// Only this swarm's side is computed (the other swarm's agent computes the other side), so
/// each ordered pair costs one division. Row i runs over all of b in groups of eight, the
/// partial last group masked.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn cross_pairs<I: Isa>(
    isa: I,
    xa: &[f64],
    ya: &[f64],
    xb: &[f64],
    yb: &[f64],
    half_contact: f64,
    coef: f64,
    fx: &mut [f64],
    fy: &mut [f64],
) -> (f64, f64) {
    assert!(ya.len() == xa.len() && fx.len() == xa.len() && fy.len() == xa.len());
    assert!(yb.len() == xb.len());
    let h = isa.splat(half_contact);
    let (xc, xr) = xb.as_chunks::<LANES>();
    let (yc, yr) = yb.as_chunks::<LANES>();
    let tail = isa.first(xr.len());
    let mut inv_sum = 0.0;
    let mut min_w = f64::INFINITY;
    for i in 0..xa.len() {
        let (xi, yi) = (xa[i], ya[i]);
        let (vxi, vyi) = (isa.splat(xi), isa.splat(yi));
        let mut row = RowSums::new(isa);
        for (xj, yj) in xc.iter().zip(yc) {
            let t = pair_terms(isa, vxi, vyi, isa.load(xj), isa.load(yj), h);
            row.add(isa, &t);
        }
        if !xr.is_empty() {
            // Padding lanes hold p_i itself, as in `intra_pairs`.
            let (xj, yj) = (isa.load_partial(xr, xi), isa.load_partial(yr, yi));
            let t = pair_terms(isa, vxi, vyi, xj, yj, h);
            row.add_masked(isa, tail, &t);
        }
        let (gx, gy, inv, min) = row.fold(isa);
        fx[i] -= coef * gx;
        fy[i] -= coef * gy;
        inv_sum += inv;
        min_w = min_nan_blind(min_w, min);
    }
    (inv_sum, min_w)
}

/// Eight f64 lanes for the pair loops, on whatever registers the CPU has.
///
/// The pair loops are written once, against [`Isa`]. Every implementation performs the same
/// IEEE-754 operation on each of the eight lanes — add, subtract, multiply, divide (all
/// correctly rounded), compare-and-select — and nothing else: no FMA, no reciprocal
/// estimate, no horizontal reduction whose order the hardware picks. So the loops give the
/// same bits on one zmm register (AVX-512F), two ymm (AVX), four xmm (SSE2, the x86-64
/// baseline) or eight scalars, and a process on a CPU without AVX-512 agrees bit for bit with
/// one that has it. Lanes are folded to scalars only by `lane_sum`/`lane_min`, in a fixed
/// order, outside this module.
///
/// Why intrinsics and not the auto-vectoriser: from plain 8-element array loops LLVM made
/// two-lane xmm code with scalar minima and register spills (~4 ns per ordered pair at
/// N = 4096); with the lanes spelled out, a group of eight pairs is one zmm division and the
/// loops run at the divider's throughput.
///
/// An instruction set is a token type: a value exists only where the CPU supports it, and a
/// vector exists only if made by a token, so the operations are safe to call and the unsafe
/// intrinsics inside them are sound.
mod lanes {
    use std::ops::{Add, Div, Mul, Sub};

    pub(super) const LANES: usize = 8;

    pub(super) trait Isa: Copy {
        /// Eight f64 lanes.
        type V: Copy
            + Add<Output = Self::V>
            + Sub<Output = Self::V>
            + Mul<Output = Self::V>
            + Div<Output = Self::V>;
        /// A set of lanes.
        type Mask: Copy;

        fn splat(self, v: f64) -> Self::V;
        fn load(self, a: &[f64; LANES]) -> Self::V;
        fn store(self, v: Self::V, a: &mut [f64; LANES]);
        /// Lanes `k..` of `m` clear, lanes `..k` set (k < LANES).
        fn first(self, k: usize) -> Self::Mask;
        /// Per lane: `a` where `m` is set, else `b`.
        fn select(self, m: Self::Mask, a: Self::V, b: Self::V) -> Self::V;
        /// Per lane: `if x < acc { x } else { acc }` (x86 `MINPD x, acc`).
        fn min(self, acc: Self::V, x: Self::V) -> Self::V;

        #[inline(always)]
        fn to_array(self, v: Self::V) -> [f64; LANES] {
            let mut a = [0.0; LANES];
            self.store(v, &mut a);
            a
        }

        /// Lanes `..s.len()` from `s` (shorter than LANES), the others `fill`.
        #[inline(always)]
        fn load_partial(self, s: &[f64], fill: f64) -> Self::V {
            let mut a = [fill; LANES];
            a[..s.len()].copy_from_slice(s);
            self.load(&a)
        }

        /// Stores lanes `..s.len()` (fewer than LANES) into `s`.
        #[inline(always)]
        fn store_partial(self, v: Self::V, s: &mut [f64]) {
            let n = s.len();
            s.copy_from_slice(&self.to_array(v)[..n]);
        }
    }

    /// Plain scalar code: the fallback off x86-64, and the reference the tests compare the
    /// x86 paths against.
    #[cfg(any(test, not(target_arch = "x86_64")))]
    pub(super) mod scalar {
        use std::ops::{Add, Div, Mul, Sub};

        use super::{Isa, LANES};

        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct Scalar;

        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct ScalarV([f64; LANES]);

        macro_rules! scalar_op {
            ($tr:ident, $f:ident, $op:tt) => {
                impl $tr for ScalarV {
                    type Output = ScalarV;
                    #[inline(always)]
                    fn $f(self, o: ScalarV) -> ScalarV {
                        ScalarV(std::array::from_fn(|l| self.0[l] $op o.0[l]))
                    }
                }
            };
        }
        scalar_op!(Add, add, +);
        scalar_op!(Sub, sub, -);
        scalar_op!(Mul, mul, *);
        scalar_op!(Div, div, /);

        impl Isa for Scalar {
            type V = ScalarV;
            type Mask = [bool; LANES];

            #[inline(always)]
            fn splat(self, v: f64) -> ScalarV {
                ScalarV([v; LANES])
            }
            #[inline(always)]
            fn load(self, a: &[f64; LANES]) -> ScalarV {
                ScalarV(*a)
            }
            #[inline(always)]
            fn store(self, v: ScalarV, a: &mut [f64; LANES]) {
                *a = v.0;
            }
            #[inline(always)]
            fn first(self, k: usize) -> [bool; LANES] {
                std::array::from_fn(|l| l < k)
            }
            #[inline(always)]
            fn select(self, m: [bool; LANES], a: ScalarV, b: ScalarV) -> ScalarV {
                ScalarV(std::array::from_fn(|l| if m[l] { a.0[l] } else { b.0[l] }))
            }
            #[inline(always)]
            fn min(self, acc: ScalarV, x: ScalarV) -> ScalarV {
                ScalarV(std::array::from_fn(|l| {
                    crate::model::min_nan_blind(acc.0[l], x.0[l])
                }))
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    pub(super) mod x86 {
        use std::arch::x86_64::*;
        use std::ops::{Add, Div, Mul, Sub};

        use super::{Isa, LANES};

        /// Implements the four operators on a vector of `R` registers, one intrinsic per
        /// register.
        macro_rules! vector_ops {
            ($v:ident, $add:ident, $sub:ident, $mul:ident, $div:ident) => {
                vector_ops!(@one $v, Add, add, $add);
                vector_ops!(@one $v, Sub, sub, $sub);
                vector_ops!(@one $v, Mul, mul, $mul);
                vector_ops!(@one $v, Div, div, $div);
            };
            (@one $v:ident, $tr:ident, $f:ident, $intr:ident) => {
                impl $tr for $v {
                    type Output = $v;
                    #[inline(always)]
                    fn $f(self, o: $v) -> $v {
                        // SAFETY: a vector exists only if its token does, i.e. where the CPU
                        // supports the instruction set.
                        $v(std::array::from_fn(|r| unsafe { $intr(self.0[r], o.0[r]) }))
                    }
                }
            };
        }

        /// SSE2: part of x86-64 itself, always there. Four xmm registers of two lanes.
        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct Sse2;

        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct Sse2V([__m128d; 4]);
        vector_ops!(Sse2V, _mm_add_pd, _mm_sub_pd, _mm_mul_pd, _mm_div_pd);

        impl Isa for Sse2 {
            type V = Sse2V;
            type Mask = Sse2V;

            // SAFETY (every method): SSE2 is part of x86-64.
            #[inline(always)]
            fn splat(self, v: f64) -> Sse2V {
                Sse2V([unsafe { _mm_set1_pd(v) }; 4])
            }
            #[inline(always)]
            fn load(self, a: &[f64; LANES]) -> Sse2V {
                // SAFETY: also, `a` holds 8 f64; register r reads a[2r..2r + 2].
                Sse2V(std::array::from_fn(|r| unsafe {
                    _mm_loadu_pd(a.as_ptr().add(2 * r))
                }))
            }
            #[inline(always)]
            fn store(self, v: Sse2V, a: &mut [f64; LANES]) {
                for (r, &x) in v.0.iter().enumerate() {
                    // SAFETY: also, `a` holds 8 f64; register r writes a[2r..2r + 2].
                    unsafe { _mm_storeu_pd(a.as_mut_ptr().add(2 * r), x) };
                }
            }
            #[inline(always)]
            fn first(self, k: usize) -> Sse2V {
                Sse2V(std::array::from_fn(|r| unsafe {
                    let k = _mm_set1_pd(k as f64);
                    let lane = _mm_setr_pd((2 * r) as f64, (2 * r + 1) as f64);
                    _mm_cmplt_pd(lane, k)
                }))
            }
            #[inline(always)]
            fn select(self, m: Sse2V, a: Sse2V, b: Sse2V) -> Sse2V {
                Sse2V(std::array::from_fn(|r| unsafe {
                    _mm_or_pd(_mm_and_pd(m.0[r], a.0[r]), _mm_andnot_pd(m.0[r], b.0[r]))
                }))
            }
            #[inline(always)]
            fn min(self, acc: Sse2V, x: Sse2V) -> Sse2V {
                Sse2V(std::array::from_fn(|r| unsafe {
                    _mm_min_pd(x.0[r], acc.0[r])
                }))
            }
            // SSE2 has no masked moves: per register, a full move, a low-half move or none.
            // (The generic byte copy would call memcpy, which costs more than a short row.)
            #[inline(always)]
            fn load_partial(self, s: &[f64], fill: f64) -> Sse2V {
                let k = s.len();
                Sse2V(std::array::from_fn(|r| unsafe {
                    let fill = _mm_set1_pd(fill);
                    // SAFETY: also, each move reads only elements below k = s.len().
                    if 2 * r + 1 < k {
                        _mm_loadu_pd(s.as_ptr().add(2 * r))
                    } else if 2 * r < k {
                        _mm_loadl_pd(fill, s.as_ptr().add(2 * r))
                    } else {
                        fill
                    }
                }))
            }
            #[inline(always)]
            fn store_partial(self, v: Sse2V, s: &mut [f64]) {
                let k = s.len();
                for (r, &x) in v.0.iter().enumerate() {
                    // SAFETY: also, each move writes only elements below k = s.len().
                    unsafe {
                        if 2 * r + 1 < k {
                            _mm_storeu_pd(s.as_mut_ptr().add(2 * r), x);
                        } else if 2 * r < k {
                            _mm_store_sd(s.as_mut_ptr().add(2 * r), x);
                        }
                    }
                }
            }
        }

        /// AVX: two ymm registers of four lanes. No FMA (a separate feature, never enabled).
        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct Avx(());

        impl Avx {
            pub(in crate::model) fn detect() -> Option<Avx> {
                is_x86_feature_detected!("avx").then_some(Avx(()))
            }
        }

        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct AvxV([__m256d; 2]);
        vector_ops!(
            AvxV,
            _mm256_add_pd,
            _mm256_sub_pd,
            _mm256_mul_pd,
            _mm256_div_pd
        );

        impl Isa for Avx {
            type V = AvxV;
            type Mask = AvxV;

            // SAFETY (every method): `self` proves the CPU has AVX.
            #[inline(always)]
            fn splat(self, v: f64) -> AvxV {
                AvxV([unsafe { _mm256_set1_pd(v) }; 2])
            }
            #[inline(always)]
            fn load(self, a: &[f64; LANES]) -> AvxV {
                // SAFETY: also, `a` holds 8 f64; register r reads a[4r..4r + 4].
                AvxV(std::array::from_fn(|r| unsafe {
                    _mm256_loadu_pd(a.as_ptr().add(4 * r))
                }))
            }
            #[inline(always)]
            fn store(self, v: AvxV, a: &mut [f64; LANES]) {
                for (r, &x) in v.0.iter().enumerate() {
                    // SAFETY: also, `a` holds 8 f64; register r writes a[4r..4r + 4].
                    unsafe { _mm256_storeu_pd(a.as_mut_ptr().add(4 * r), x) };
                }
            }
            #[inline(always)]
            fn first(self, k: usize) -> AvxV {
                AvxV(std::array::from_fn(|r| unsafe {
                    let b = (4 * r) as f64;
                    let lane = _mm256_setr_pd(b, b + 1.0, b + 2.0, b + 3.0);
                    _mm256_cmp_pd::<_CMP_LT_OQ>(lane, _mm256_set1_pd(k as f64))
                }))
            }
            #[inline(always)]
            fn select(self, m: AvxV, a: AvxV, b: AvxV) -> AvxV {
                AvxV(std::array::from_fn(|r| unsafe {
                    _mm256_blendv_pd(b.0[r], a.0[r], m.0[r])
                }))
            }
            #[inline(always)]
            fn min(self, acc: AvxV, x: AvxV) -> AvxV {
                AvxV(std::array::from_fn(|r| unsafe {
                    _mm256_min_pd(x.0[r], acc.0[r])
                }))
            }
            // `vmaskmovpd`: masked-off lanes are not accessed, so reading or writing past the
            // end of `s` is fine; pointers past it are formed with `wrapping_add`.
            #[inline(always)]
            fn load_partial(self, s: &[f64], fill: f64) -> AvxV {
                let m = self.first(s.len());
                AvxV(std::array::from_fn(|r| unsafe {
                    let m = _mm256_castpd_si256(m.0[r]);
                    // SAFETY: also, the masked load reads only elements below s.len().
                    let v = _mm256_maskload_pd(s.as_ptr().wrapping_add(4 * r), m);
                    _mm256_blendv_pd(_mm256_set1_pd(fill), v, _mm256_castsi256_pd(m))
                }))
            }
            #[inline(always)]
            fn store_partial(self, v: AvxV, s: &mut [f64]) {
                let m = self.first(s.len());
                for r in 0..2 {
                    // SAFETY: also, the masked store writes only elements below s.len().
                    unsafe {
                        let m = _mm256_castpd_si256(m.0[r]);
                        _mm256_maskstore_pd(s.as_mut_ptr().wrapping_add(4 * r), m, v.0[r]);
                    }
                }
            }
        }

        /// AVX-512F: one zmm register holds all eight lanes; masks are native, so the partial
        /// group of a row is loaded and stored with masked moves.
        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct Avx512(());

        impl Avx512 {
            pub(in crate::model) fn detect() -> Option<Avx512> {
                is_x86_feature_detected!("avx512f").then_some(Avx512(()))
            }
        }

        #[derive(Debug, Clone, Copy)]
        pub(in crate::model) struct Avx512V([__m512d; 1]);
        vector_ops!(
            Avx512V,
            _mm512_add_pd,
            _mm512_sub_pd,
            _mm512_mul_pd,
            _mm512_div_pd
        );

        impl Isa for Avx512 {
            type V = Avx512V;
            type Mask = __mmask8;

            // SAFETY (every method): `self` proves the CPU has AVX-512F.
            #[inline(always)]
            fn splat(self, v: f64) -> Avx512V {
                Avx512V([unsafe { _mm512_set1_pd(v) }])
            }
            #[inline(always)]
            fn load(self, a: &[f64; LANES]) -> Avx512V {
                // SAFETY: also, `a` holds 8 f64.
                Avx512V([unsafe { _mm512_loadu_pd(a.as_ptr()) }])
            }
            #[inline(always)]
            fn store(self, v: Avx512V, a: &mut [f64; LANES]) {
                // SAFETY: also, `a` holds 8 f64.
                unsafe { _mm512_storeu_pd(a.as_mut_ptr(), v.0[0]) }
            }
            #[inline(always)]
            fn first(self, k: usize) -> __mmask8 {
                debug_assert!(k < LANES);
                ((1u32 << k) - 1) as __mmask8
            }
            #[inline(always)]
            fn select(self, m: __mmask8, a: Avx512V, b: Avx512V) -> Avx512V {
                Avx512V([unsafe { _mm512_mask_blend_pd(m, b.0[0], a.0[0]) }])
            }
            #[inline(always)]
            fn min(self, acc: Avx512V, x: Avx512V) -> Avx512V {
                Avx512V([unsafe { _mm512_min_pd(x.0[0], acc.0[0]) }])
            }
            #[inline(always)]
            fn load_partial(self, s: &[f64], fill: f64) -> Avx512V {
                let m = self.first(s.len());
                // SAFETY: also, the masked load touches only s[..s.len()].
                Avx512V([unsafe { _mm512_mask_loadu_pd(_mm512_set1_pd(fill), m, s.as_ptr()) }])
            }
            #[inline(always)]
            fn store_partial(self, v: Avx512V, s: &mut [f64]) {
                let m = self.first(s.len());
                // SAFETY: also, the masked store touches only s[..s.len()].
                unsafe { _mm512_mask_storeu_pd(s.as_mut_ptr(), m, v.0[0]) }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// splitmix64: a tiny deterministic generator, enough for test configurations.
    struct Rng(u64);

    impl Rng {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }

        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.unit()
        }
    }

    /// Random swarms of the given sizes and random gains, radii and obstacles. Positions are
    /// uniform in a box of side `side`: a small side packs them, so some pairs are close to
    /// (or inside) contact and the values span many orders of magnitude.
    fn random_case(
        rng: &mut Rng,
        counts: &[usize],
        obstacles: usize,
        side: f64,
    ) -> (Model, Vec<SwarmPositions>) {
        let swarms = counts
            .iter()
            .map(|&count| SwarmParams {
                count,
                radius: rng.range(0.05, 0.8),
                target: Vector2::new(rng.range(-50.0, 150.0), rng.range(-50.0, 150.0)),
                target_radius: 0.5,
                gains: Gains {
                    alpha: rng.range(0.0, 60.0),
                    beta: rng.range(0.0, 20.0),
                    gamma: rng.range(0.0, 1.0),
                    lambda: rng.range(0.0, 20.0),
                    eta: rng.range(0.0, 20.0),
                    mu: 0.001,
                    phi: 0.001,
                },
            })
            .collect();
        let obstacles = (0..obstacles)
            .map(|_| Obstacle {
                center: Vector2::new(rng.range(0.0, side), rng.range(0.0, side)),
                radius: rng.range(0.1, 3.0),
            })
            .collect();
        let all = counts
            .iter()
            .map(|&n| SwarmPositions {
                xs: (0..n).map(|_| rng.range(0.0, side)).collect(),
                ys: (0..n).map(|_| rng.range(0.0, side)).collect(),
            })
            .collect();
        (Model::new(swarms, obstacles), all)
    }

    #[test]
    fn an_evaluation_split_among_threads_has_the_bits_of_one() {
        let mut rng = Rng(0x0000_ddb1_a5e5);
        for counts in [&[700, 500, 300][..], &[1100, 1100]] {
            let (model, all) = random_case(&mut rng, counts, 2, 300.0);
            let one = model.evaluate(&all);
            for threads in [2, 3] {
                let split = model.evaluate_split(&all, Split::of(threads));
                let bits = |e: &Evaluation| {
                    let mut v = vec![e.lyapunov, e.min_q, e.min_w, e.min_o, e.gap_q, e.gap_w];
                    v.push(e.gap_o);
                    for s in &e.swarms {
                        v.extend([s.s, s.t, s.min_q, s.min_w, s.min_o, s.gap_q, s.gap_w]);
                        v.extend([s.gap_o, s.centroid.x, s.centroid.y]);
                    }
                    for p in e.gradients.iter().chain(&e.velocities) {
                        v.extend(p.xs.iter().chain(&p.ys));
                    }
                    v.into_iter().map(f64::to_bits).collect::<Vec<u64>>()
                };
                assert_eq!(bits(&one), bits(&split), "{counts:?} on {threads} threads");
            }
        }
    }

    /// `eval_swarm` of swarm `p` on every instruction set this CPU has, plain scalar first.
    fn every_path(
        model: &Model,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
    ) -> Vec<(&'static str, SwarmEval, SwarmPositions)> {
        let mut out = Vec::new();
        let mut run = |name, f: &mut dyn FnMut(&mut SwarmPositions) -> SwarmEval| {
            // A stale, wrong-sized gradient buffer: eval_swarm must overwrite it fully.
            let mut grad = SwarmPositions {
                xs: vec![f64::NAN; 3],
                ys: vec![1.0; 3],
            };
            let e = f(&mut grad);
            out.push((name, e, grad));
        };
        run("scalar", &mut |g| {
            model.eval_swarm_with(lanes::scalar::Scalar, p, all, centres, g)
        });
        #[cfg(target_arch = "x86_64")]
        {
            use lanes::x86::{Avx, Avx512, Sse2};
            run("sse2", &mut |g| {
                model.eval_swarm_with(Sse2, p, all, centres, g)
            });
            if let Some(isa) = Avx::detect() {
                // SAFETY: the token proves AVX.
                run("avx", &mut |g| unsafe {
                    let own = model.eval_own_avx(isa, p, &all[p], centres[p], g);
                    model.finish_swarm_avx(isa, p, all, centres, own, g)
                });
            }
            if let Some(isa) = Avx512::detect() {
                // SAFETY: the token proves AVX-512F.
                run("avx512", &mut |g| unsafe {
                    let own = model.eval_own_avx512(isa, p, &all[p], centres[p], g);
                    model.finish_swarm_avx512(isa, p, all, centres, own, g)
                });
            }
        }
        run("dispatch", &mut |g| model.eval_swarm(p, all, centres, g));
        out
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The core promise: every instruction-set path gives the same bits — gradient, S, T and
    /// the three minima — on random configurations whose swarm sizes are not multiples of the
    /// eight lanes (partial groups, one-individual swarms, rows shorter than a group).
    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let sizes = [1, 2, 3, 5, 7, 8, 9, 15, 16, 17, 23, 31, 33, 64, 100];
        let mut rng = Rng(0x5eed);
        let mut paths_seen = std::collections::BTreeSet::new();
        let mut cases = 0;
        for round in 0..120 {
            let k = 1 + round % 3;
            let counts: Vec<usize> = (0..k)
                .map(|_| sizes[(rng.unit() * sizes.len() as f64) as usize])
                .collect();
            // Loose, packed (near contact) and overlapping (outside D: the bits must agree
            // there too, the monitor reports those values).
            let side = [200.0, 20.0, 3.0][round % 3];
            let (model, all) = random_case(&mut rng, &counts, round % 4, side);
            let centres = model.centres(&all);
            for p in 0..k {
                let results = every_path(&model, p, &all, &centres);
                let (_, e0, g0) = &results[0];
                assert_eq!(g0.len(), counts[p]);
                for (name, e, g) in &results[1..] {
                    paths_seen.insert(*name);
                    let what = format!("{name} vs scalar, swarm {p} of sizes {counts:?}");
                    assert_eq!(bits(&g.xs), bits(&g0.xs), "grad x: {what}");
                    assert_eq!(bits(&g.ys), bits(&g0.ys), "grad y: {what}");
                    let scalars = |e: &SwarmEval| {
                        bits(&[
                            e.centroid.x,
                            e.centroid.y,
                            e.t,
                            e.s,
                            e.min_q,
                            e.min_w,
                            e.min_o,
                        ])
                    };
                    assert_eq!(scalars(e), scalars(e0), "S, T, minima: {what}");
                }
                cases += 1;
            }
        }
        eprintln!("compared {cases} swarm evaluations on paths {paths_seen:?}");
        #[cfg(target_arch = "x86_64")]
        {
            assert!(paths_seen.contains("sse2"));
            if std::arch::is_x86_feature_detected!("avx512f") {
                assert!(paths_seen.contains("avx512"));
            }
        }
    }

    /// The pair loops (symmetry, lanes, masked tails) against DESIGN §1 written out directly,
    /// over ordered pairs with no tricks.
    #[test]
    fn pair_loops_match_the_formula() {
        let mut rng = Rng(7);
        for round in 0..40 {
            let counts: Vec<usize> = (0..1 + round % 3)
                .map(|_| 1 + (rng.unit() * 40.0) as usize)
                .collect();
            let (model, all) = random_case(&mut rng, &counts, round % 3, 150.0);
            let centres = model.centres(&all);
            for (p, pos) in all.iter().enumerate() {
                let sp = &model.swarms[p];
                let g = sp.gains;
                let (c, t_p) = (centres[p].centroid, centres[p].t);
                let n = pos.len();
                let mut s = 0.0;
                let mut grad = vec![Vector2::zeros(); n];
                let (mut min_q, mut min_w, mut min_o) =
                    (f64::INFINITY, f64::INFINITY, f64::INFINITY);
                // Edge gaps straight from distances, not through Q, W and O.
                let (mut gap_q, mut gap_w, mut gap_o) =
                    (f64::INFINITY, f64::INFINITY, f64::INFINITY);
                for (m, gm) in grad.iter_mut().enumerate() {
                    let pm = pos.point(m);
                    s += g.gamma * 0.5 * (pm.coords - c).norm_squared();
                    for j in (0..n).filter(|&j| j != m) {
                        let q = half_gap(pm, pos.point(j), 2.0 * sp.radius);
                        s += g.beta / q;
                        min_q = min_q.min(q);
                        gap_q = gap_q.min((pm - pos.point(j)).norm() - 2.0 * sp.radius);
                        *gm -= 2.0 * g.beta * t_p * (pm - pos.point(j)) / (q * q);
                    }
                    for (l, other) in all.iter().enumerate().filter(|&(l, _)| l != p) {
                        let rl = model.swarms[l].radius;
                        let coef = g.lambda * t_p + model.swarms[l].gains.lambda * centres[l].t;
                        for j in 0..other.len() {
                            let w = half_gap(pm, other.point(j), sp.radius + rl);
                            s += g.lambda / w;
                            min_w = min_w.min(w);
                            gap_w = gap_w.min((pm - other.point(j)).norm() - sp.radius - rl);
                            *gm -= coef * (pm - other.point(j)) / (w * w);
                        }
                    }
                    for ob in &model.obstacles {
                        let o = half_gap(pm, Point2::from(ob.center), sp.radius + ob.radius);
                        s += g.eta / o;
                        min_o = min_o.min(o);
                        gap_o = gap_o.min((pm.coords - ob.center).norm() - sp.radius - ob.radius);
                        *gm -= g.eta * t_p * (pm.coords - ob.center) / (o * o);
                    }
                }
                for (m, gm) in grad.iter_mut().enumerate() {
                    *gm += (g.alpha + s) * (c - sp.target) / n as f64
                        + g.gamma * t_p * (pos.vector(m) - c);
                }

                let mut out = SwarmPositions::default();
                let e = model.eval_swarm(p, &all, &centres, &mut out);
                let close =
                    |a: f64, b: f64| (a - b).abs() <= 1e-10 * a.abs().max(b.abs()).max(1e-3);
                assert!(close(e.s, s), "S {} vs {}", e.s, s);
                assert_eq!((e.min_q, e.min_w, e.min_o), (min_q, min_w, min_o));
                for (got, want, set) in [
                    (e.gap_q, gap_q, "Q"),
                    (e.gap_w, gap_w, "W"),
                    (e.gap_o, gap_o, "O"),
                ] {
                    let ok = if want.is_finite() {
                        (got - want).abs() <= 1e-9 * want.abs().max(1.0)
                    } else {
                        got == want
                    };
                    assert!(ok, "gap {set}: {got} vs {want}");
                }
                let scale = grad.iter().map(|v| v.norm()).fold(1e-3, f64::max);
                for (m, gm) in grad.iter().enumerate() {
                    let d = (out.vector(m) - gm).norm();
                    assert!(d <= 1e-10 * scale, "grad {m}: {} vs {gm}", out.vector(m));
                }
            }
        }
    }
}
