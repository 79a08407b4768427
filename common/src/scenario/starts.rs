//! Seeded sampling of start positions in a box: pinned, as every saved run depends on it.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

/// Draws uniform numbers in [0, 1) from 53 random bits: the same on every platform.
fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Draws attempts per individual before a box is declared too small.
const DRAWS_PER_INDIVIDUAL: usize = 10_000;

/// Draws in all, per individual, before a box is declared too crowded (on top of a fixed
/// allowance): random placement slows to a crawl near its jamming density, long before the
/// box is geometrically full, and a large swarm must fail in seconds rather than hours.
const DRAWS_PER_INDIVIDUAL_TOTAL: usize = 20;
const DRAWS_ALLOWANCE: usize = 1_000_000;

/// An upper bound on how many points with pairwise distance ≥ `sep` a box holds: the disks of
/// radius sep/2 around them are disjoint and lie inside the box grown by sep/2 on every side.
fn box_capacity(b: [[f64; 2]; 2], sep: f64) -> f64 {
    let (w, h) = (b[1][0] - b[0][0], b[1][1] - b[0][1]);
    (w + sep) * (h + sep) / (std::f64::consts::PI * sep * sep / 4.0)
}

/// Samples `count` points in the box, each at least `sep` from every earlier one (a point too
/// close is redrawn). Returns why it gave up when the box is too small or too crowded.
pub(super) fn sample_box(
    seed: u64,
    swarm: usize,
    count: usize,
    b: [[f64; 2]; 2],
    sep: f64,
) -> Result<Vec<[f64; 2]>, String> {
    let capacity = box_capacity(b, sep);
    if count as f64 > capacity {
        return Err(format!(
            "at most {} points {sep} apart fit in it, even packed perfectly",
            capacity.floor()
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(swarm as u64);
    let mut grid = Grid::new(b, sep, count);
    let (w, h) = (b[1][0] - b[0][0], b[1][1] - b[0][1]);
    let budget = count
        .saturating_mul(DRAWS_PER_INDIVIDUAL_TOTAL)
        .saturating_add(DRAWS_ALLOWANCE);
    let mut draws = 0usize;
    while grid.pts.len() < count {
        let mut placed = false;
        for _ in 0..DRAWS_PER_INDIVIDUAL {
            if draws == budget {
                return Err(format!(
                    "random placement found room for only {} of the {count} individuals in {budget} draws",
                    grid.pts.len()
                ));
            }
            draws += 1;
            let x = b[0][0] + unit(&mut rng) * w;
            let y = b[0][1] + unit(&mut rng) * h;
            if grid.place(x, y) {
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(format!(
                "after placing {} individuals, {DRAWS_PER_INDIVIDUAL} draws in a row found no free place for the next one",
                grid.pts.len()
            ));
        }
    }
    Ok(grid.pts)
}

const NONE: u32 = u32::MAX;

/// The points placed so far, in a grid of cells at least `sep` wide (a little more, against
/// rounding): a point closer than `sep` to a new point lies in one of the 3 × 3 cells around
/// it, so this accepts exactly the points that a test against every earlier point accepts, in
/// O(1) instead of O(count). Cells are widened so that the grid has O(count) of them.
struct Grid {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    sep2: f64,
    pts: Vec<[f64; 2]>,
    // Singly linked lists of the points in each cell: head per cell, next per point.
    head: Vec<u32>,
    next: Vec<u32>,
}

impl Grid {
    fn new(b: [[f64; 2]; 2], sep: f64, count: usize) -> Self {
        let (w, h) = (b[1][0] - b[0][0], b[1][1] - b[0][1]);
        let n = count as f64;
        let cell = (sep.max((w * h / n).sqrt()).max(w.max(h) / n)) * (1.0 + 1e-6);
        let nx = ((w / cell).floor() as usize).saturating_add(1);
        let ny = ((h / cell).floor() as usize).saturating_add(1);
        Grid {
            origin: b[0],
            cell,
            nx,
            ny,
            sep2: sep * sep,
            pts: Vec::with_capacity(count),
            head: vec![NONE; nx.saturating_mul(ny)],
            next: Vec::with_capacity(count),
        }
    }

    fn cell_of(&self, x: f64, y: f64) -> (usize, usize) {
        (
            (((x - self.origin[0]) / self.cell).floor().max(0.0) as usize).min(self.nx - 1),
            (((y - self.origin[1]) / self.cell).floor().max(0.0) as usize).min(self.ny - 1),
        )
    }

    /// Whether no placed point is closer than `sep` to (x, y).
    fn is_clear(&self, (cx, cy): (usize, usize), x: f64, y: f64) -> bool {
        for gy in cy.saturating_sub(1)..=(cy + 1).min(self.ny - 1) {
            for gx in cx.saturating_sub(1)..=(cx + 1).min(self.nx - 1) {
                let mut j = self.head[gy * self.nx + gx];
                while j != NONE {
                    let p = self.pts[j as usize];
                    let (dx, dy) = (p[0] - x, p[1] - y);
                    if dx * dx + dy * dy < self.sep2 {
                        return false;
                    }
                    j = self.next[j as usize];
                }
            }
        }
        true
    }

    /// Places (x, y) if it is clear of every placed point.
    fn place(&mut self, x: f64, y: f64) -> bool {
        let (cx, cy) = self.cell_of(x, y);
        if !self.is_clear((cx, cy), x, y) {
            return false;
        }
        let c = cy * self.nx + cx;
        self.next.push(self.head[c]);
        self.head[c] = self.pts.len() as u32;
        self.pts.push([x, y]);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_is_pinned() {
        // Fixed expectations: a change of RNG or of the draw order breaks every saved run.
        let pts = sample_box(1, 0, 3, [[0.0, 0.0], [15.0, 15.0]], 3.0).expect("sample");
        assert_eq!(pts[0], [6.037284954972721, 1.2057556339467297]);
        assert_eq!(pts[2], [4.255358869556065, 10.659153355216631]);
        let blue = sample_box(1, 1, 1, [[45.0, 0.0], [60.0, 15.0]], 3.0).expect("sample");
        assert_eq!(blue[0], [57.778682412662775, 0.7637004900304217]);
        let other = sample_box(1, 1, 3, [[0.0, 0.0], [15.0, 15.0]], 3.0).expect("sample");
        assert_ne!(pts, other, "each swarm draws from its own stream");
    }
}
