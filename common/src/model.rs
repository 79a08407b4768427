//! The LbCS model of DESIGN §1: K swarms, M disk obstacles, the Lyapunov function
//! L = Σ_k T_k (α_k + S_k) and its closed-form gradient.
//!
//! The per-swarm evaluation [`Model::eval_swarm`] is the single source of every number the
//! processes exchange: an agent calls it for its own swarm, `reference` calls it for every
//! swarm, the monitor calls it to check what it logs. Because all of them run this one
//! function on the same f64 inputs, a distributed run is bit-identical to the reference.
//!
//! Positions are kept as structure-of-arrays ([`SwarmPositions`]) so the pair loops vectorise;
//! the public API also speaks nalgebra vectors.

use nalgebra::{Point2, Vector2};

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
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SwarmPositions {
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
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
}

/// The whole configuration evaluated: what `eval`, the monitor and the reference log.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub lyapunov: f64,
    pub min_q: f64,
    pub min_w: f64,
    pub min_o: f64,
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

/// The model: swarm parameters and obstacles; evaluation needs only positions.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    pub swarms: Vec<SwarmParams>,
    pub obstacles: Vec<Obstacle>,
}

const LANES: usize = 8;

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
    pub fn eval_swarm(
        &self,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx") {
                // SAFETY: the CPU supports AVX (checked just above). The AVX build runs the
                // same IEEE operations in the same order (no FMA), so it gives the same bits.
                return unsafe { self.eval_swarm_avx(p, all, centres, grad) };
            }
        }
        self.eval_swarm_portable(p, all, centres, grad)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn eval_swarm_avx(
        &self,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        self.eval_swarm_inline(p, all, centres, grad)
    }

    fn eval_swarm_portable(
        &self,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        self.eval_swarm_inline(p, all, centres, grad)
    }

    #[inline(always)]
    fn eval_swarm_inline(
        &self,
        p: usize,
        all: &[SwarmPositions],
        centres: &[SwarmCentre],
        grad: &mut SwarmPositions,
    ) -> SwarmEval {
        let sp = &self.swarms[p];
        let g = sp.gains;
        let pos = &all[p];
        let n = pos.len();
        let centre = centres[p];
        let t_p = centre.t;
        grad.xs.clear();
        grad.xs.resize(n, 0.0);
        grad.ys.clear();
        grad.ys.resize(n, 0.0);

        // Intra-swarm pairs, each unordered pair once: Σ_{j≠m} (p_m − p_j)/Q² into grad.
        let half_contact_intra = 2.0 * sp.radius * sp.radius;
        let (inv_q_sum, min_q) = intra_pairs(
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

        // Inter-swarm pairs, from this swarm's side: the weight λ_p T_p + λ_l T_l.
        let mut inv_w_sum = 0.0;
        let mut min_w = f64::INFINITY;
        for (l, other) in all.iter().enumerate() {
            if l == p {
                continue;
            }
            let rsum = sp.radius + self.swarms[l].radius;
            let half_contact = 0.5 * rsum * rsum;
            let coef = g.lambda * t_p + self.swarms[l].gains.lambda * centres[l].t;
            let (s, m) = cross_pairs(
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
        }

        // Obstacles: few, so a plain loop.
        let mut inv_o_sum = 0.0;
        let mut min_o = f64::INFINITY;
        let obstacle_coef = g.eta * t_p;
        for ob in &self.obstacles {
            let rsum = sp.radius + ob.radius;
            let half_contact = 0.5 * rsum * rsum;
            for i in 0..n {
                let dx = pos.xs[i] - ob.center.x;
                let dy = pos.ys[i] - ob.center.y;
                let o = 0.5 * (dx * dx + dy * dy) - half_contact;
                let inv = 1.0 / o;
                inv_o_sum += inv;
                min_o = min_o.min(o);
                let f = obstacle_coef * (inv * inv);
                grad.xs[i] -= f * dx;
                grad.ys[i] -= f * dy;
            }
        }

        // Cohesion Σ_i R_pi.
        let c = centre.centroid;
        let mut r_sum = 0.0;
        for i in 0..n {
            let dx = pos.xs[i] - c.x;
            let dy = pos.ys[i] - c.y;
            r_sum += 0.5 * (dx * dx + dy * dy);
        }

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
        }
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
        let centres = self.centres(all);
        let mut swarms = Vec::with_capacity(all.len());
        let mut gradients = Vec::with_capacity(all.len());
        let mut velocities = Vec::with_capacity(all.len());
        for p in 0..all.len() {
            let mut grad = SwarmPositions::default();
            let mut vel = SwarmPositions::default();
            swarms.push(self.eval_swarm(p, all, &centres, &mut grad));
            self.gradient_to_velocity(p, &grad, &mut vel);
            gradients.push(grad);
            velocities.push(vel);
        }
        Evaluation {
            lyapunov: lyapunov_from_parts(&self.swarms, &swarms),
            min_q: swarms.iter().map(|s| s.min_q).fold(f64::INFINITY, f64::min),
            min_w: swarms.iter().map(|s| s.min_w).fold(f64::INFINITY, f64::min),
            min_o: swarms.iter().map(|s| s.min_o).fold(f64::INFINITY, f64::min),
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

/// `min` as one compare-and-select, so it vectorises (a NaN never wins; NaN is caught by the
/// finiteness checks, not by the minimum).
#[inline(always)]
fn min_nan_blind(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// For every unordered pair i < j of one swarm: accumulates (p_i − p_j)/Q² into (fx_i, fy_i)
/// and subtracts it from (fx_j, fy_j). Returns (Σ 1/Q over unordered pairs, min Q).
#[inline(always)]
fn intra_pairs(
    xs: &[f64],
    ys: &[f64],
    half_contact: f64,
    fx: &mut [f64],
    fy: &mut [f64],
) -> (f64, f64) {
    let n = xs.len();
    let mut inv_sum = 0.0;
    let mut min_q = f64::INFINITY;
    for i in 0..n {
        let (xi, yi) = (xs[i], ys[i]);
        let (fx_head, fx_tail) = fx.split_at_mut(i + 1);
        let (fy_head, fy_tail) = fy.split_at_mut(i + 1);
        let xt = &xs[i + 1..];
        let yt = &ys[i + 1..];
        let mut ax = [0.0; LANES];
        let mut ay = [0.0; LANES];
        let mut as_ = [0.0; LANES];
        let mut am = [f64::INFINITY; LANES];
        let full = xt.len() / LANES * LANES;
        for (((xj, yj), fxj), fyj) in xt[..full]
            .chunks_exact(LANES)
            .zip(yt[..full].chunks_exact(LANES))
            .zip(fx_tail[..full].chunks_exact_mut(LANES))
            .zip(fy_tail[..full].chunks_exact_mut(LANES))
        {
            for l in 0..LANES {
                let dx = xi - xj[l];
                let dy = yi - yj[l];
                let q = 0.5 * (dx * dx + dy * dy) - half_contact;
                let inv = 1.0 / q;
                let inv2 = inv * inv;
                as_[l] += inv;
                am[l] = min_nan_blind(am[l], q);
                let gx = inv2 * dx;
                let gy = inv2 * dy;
                ax[l] += gx;
                ay[l] += gy;
                fxj[l] -= gx;
                fyj[l] -= gy;
            }
        }
        for j in full..xt.len() {
            let l = j - full;
            let dx = xi - xt[j];
            let dy = yi - yt[j];
            let q = 0.5 * (dx * dx + dy * dy) - half_contact;
            let inv = 1.0 / q;
            let inv2 = inv * inv;
            as_[l] += inv;
            am[l] = min_nan_blind(am[l], q);
            let gx = inv2 * dx;
            let gy = inv2 * dy;
            ax[l] += gx;
            ay[l] += gy;
            fx_tail[j] -= gx;
            fy_tail[j] -= gy;
        }
        fx_head[i] += lane_sum(&ax);
        fy_head[i] += lane_sum(&ay);
        inv_sum += lane_sum(&as_);
        min_q = min_q.min(lane_min(&am));
    }
    (inv_sum, min_q)
}

/// For every i of swarm a and j of swarm b: adds −coef Σ_j (p_i − p_j)/W² to (fx_i, fy_i).
/// Returns (Σ 1/W, min W).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn cross_pairs(
    xa: &[f64],
    ya: &[f64],
    xb: &[f64],
    yb: &[f64],
    half_contact: f64,
    coef: f64,
    fx: &mut [f64],
    fy: &mut [f64],
) -> (f64, f64) {
    let mut inv_sum = 0.0;
    let mut min_w = f64::INFINITY;
    let full = xb.len() / LANES * LANES;
    for i in 0..xa.len() {
        let (xi, yi) = (xa[i], ya[i]);
        let mut ax = [0.0; LANES];
        let mut ay = [0.0; LANES];
        let mut as_ = [0.0; LANES];
        let mut am = [f64::INFINITY; LANES];
        for (xj, yj) in xb[..full]
            .chunks_exact(LANES)
            .zip(yb[..full].chunks_exact(LANES))
        {
            for l in 0..LANES {
                let dx = xi - xj[l];
                let dy = yi - yj[l];
                let w = 0.5 * (dx * dx + dy * dy) - half_contact;
                let inv = 1.0 / w;
                let inv2 = inv * inv;
                as_[l] += inv;
                am[l] = min_nan_blind(am[l], w);
                ax[l] += inv2 * dx;
                ay[l] += inv2 * dy;
            }
        }
        for j in full..xb.len() {
            let l = j - full;
            let dx = xi - xb[j];
            let dy = yi - yb[j];
            let w = 0.5 * (dx * dx + dy * dy) - half_contact;
            let inv = 1.0 / w;
            let inv2 = inv * inv;
            as_[l] += inv;
            am[l] = min_nan_blind(am[l], w);
            ax[l] += inv2 * dx;
            ay[l] += inv2 * dy;
        }
        fx[i] -= coef * lane_sum(&ax);
        fy[i] -= coef * lane_sum(&ay);
        inv_sum += lane_sum(&as_);
        min_w = min_w.min(lane_min(&am));
    }
    (inv_sum, min_w)
}
