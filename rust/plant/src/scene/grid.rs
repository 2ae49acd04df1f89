//! A uniform grid over the obstacles' horizontal footprints, so that a query bounded by a reach
//! ([`super::Scene::near`], [`super::Scene::in_reach`]) visits the obstacles near the point
//! instead of all of them: its cost grows with the obstacles in reach, not with the scene.
//!
//! Each obstacle is listed in every cell its footprint's bounding box (x, y) overlaps. An
//! obstacle whose clearance from `p` is below `reach` has its surface, and so its footprint,
//! within `reach + vehicle radius` of `p` horizontally (the horizontal distance is at most the
//! distance): the cells of the square of that half-width around `p` hold every such obstacle.
//! An obstacle listed in several of those cells is reported once, from the first of them in the
//! scan order (the lowest cell index on each axis of the overlap). The grid is derived from the
//! obstacles at construction, never serialised, and is only built for scenes with at least
//! [`MIN_OBSTACLES`] obstacles (below that a plain scan is as fast).

use nalgebra::Vector3;

use super::Obstacle;

/// Fewest obstacles for which a scene builds its grid.
pub(super) const MIN_OBSTACLES: usize = 16;

/// Most cells per obstacle.
const CELLS_PER_OBSTACLE: usize = 4;

/// Cells of the footprints' bounding box, obstacles per cell (compressed rows).
#[derive(Clone, Default)]
pub(super) struct Grid {
    origin: [f64; 2],
    cell: f64,
    dims: [usize; 2],
    /// Cell `c`'s obstacles are `items[start[c]..start[c + 1]]` (c = ix + iy·nx).
    start: Vec<u32>,
    items: Vec<u32>,
    /// First cell (ix, iy) of each obstacle's footprint.
    first: Vec<[u32; 2]>,
}

impl std::fmt::Debug for Grid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Grid({} × {} cells)", self.dims[0], self.dims[1])
    }
}

/// Derived from the obstacles: equal for equal scenes.
impl PartialEq for Grid {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Horizontal bounding box `[x0, y0, x1, y1]` of `o`.
fn footprint(o: &Obstacle) -> [f64; 4] {
    match *o {
        Obstacle::Sphere { center, radius } => [
            center[0] - radius,
            center[1] - radius,
            center[0] + radius,
            center[1] + radius,
        ],
        Obstacle::Cylinder { center, radius, .. } => [
            center[0] - radius,
            center[1] - radius,
            center[0] + radius,
            center[1] + radius,
        ],
        Obstacle::Box { min, max, .. } => [min[0], min[1], max[0], max[1]],
    }
}

impl Grid {
    /// The grid of `obstacles` (empty below [`MIN_OBSTACLES`]).
    pub(super) fn new(obstacles: &[Obstacle]) -> Self {
        let n = obstacles.len();
        if n < MIN_OBSTACLES {
            return Self::default();
        }
        let boxes: Vec<[f64; 4]> = obstacles.iter().map(footprint).collect();
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut widest = 0.0f64;
        for b in &boxes {
            for a in 0..2 {
                lo[a] = lo[a].min(b[a]);
                hi[a] = hi[a].max(b[a + 2]);
            }
            widest = widest.max((b[2] - b[0]).max(b[3] - b[1]));
        }
        let span = [(hi[0] - lo[0]).max(1e-9), (hi[1] - lo[1]).max(1e-9)];
        // About one obstacle per cell, no cell narrower than a hundredth of the widest
        // footprint, at most CELLS_PER_OBSTACLE cells per obstacle.
        let mut cell = (span[0] * span[1] / n as f64).sqrt().max(widest / 100.0);
        let count = |cell: f64| {
            [
                ((span[0] / cell).ceil() as usize).max(1),
                ((span[1] / cell).ceil() as usize).max(1),
            ]
        };
        let mut dims = count(cell);
        while dims[0] * dims[1] > CELLS_PER_OBSTACLE * n {
            cell *= 1.5;
            dims = count(cell);
        }
        let index =
            |v: f64, a: usize| (((v - lo[a]) / cell).floor().max(0.0) as usize).min(dims[a] - 1);
        let ranges: Vec<[usize; 4]> = boxes
            .iter()
            .map(|b| {
                [
                    index(b[0], 0),
                    index(b[1], 1),
                    index(b[2], 0),
                    index(b[3], 1),
                ]
            })
            .collect();
        let cells = dims[0] * dims[1];
        let mut start = vec![0u32; cells + 1];
        for r in &ranges {
            for iy in r[1]..=r[3] {
                for ix in r[0]..=r[2] {
                    start[ix + iy * dims[0] + 1] += 1;
                }
            }
        }
        for c in 0..cells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; start[cells] as usize];
        for (i, r) in ranges.iter().enumerate() {
            for iy in r[1]..=r[3] {
                for ix in r[0]..=r[2] {
                    let c = ix + iy * dims[0];
                    items[fill[c] as usize] = i as u32;
                    fill[c] += 1;
                }
            }
        }
        Self {
            origin: lo,
            cell,
            dims,
            start,
            items,
            first: ranges.iter().map(|r| [r[0] as u32, r[1] as u32]).collect(),
        }
    }

    /// Whether the grid was built (else callers scan every obstacle).
    pub(super) fn is_built(&self) -> bool {
        !self.start.is_empty()
    }

    /// Side of a cell [m].
    pub(super) fn cell(&self) -> f64 {
        self.cell
    }

    /// A half-width whose square around `p` (finite) covers every cell.
    pub(super) fn reach_all(&self, p: &Vector3<f64>) -> f64 {
        let mut d = 0.0f64;
        for a in 0..2 {
            let (lo, hi) = (
                self.origin[a],
                self.origin[a] + self.dims[a] as f64 * self.cell,
            );
            d = d.max((p[a] - lo).abs()).max((hi - p[a]).abs());
        }
        d
    }

    /// Call `visit` once for each obstacle whose footprint's cells meet the square of half-width
    /// `d` around `p` (horizontally): a superset of the obstacles within `d` of `p`.
    pub(super) fn candidates(&self, p: &Vector3<f64>, d: f64, mut visit: impl FnMut(usize)) {
        let range = |v: f64, a: usize| {
            let f = |x: f64| ((x - self.origin[a]) / self.cell).floor();
            let (i0, i1) = (f(v - d), f(v + d));
            let top = (self.dims[a] - 1) as f64;
            // (NaN or a square beside the grid on this axis: no cell.)
            if !(i1 >= 0.0 && i0 <= top) {
                return None;
            }
            Some((i0.max(0.0) as usize, i1.min(top) as usize))
        };
        let (Some((x0, x1)), Some((y0, y1))) = (range(p.x, 0), range(p.y, 1)) else {
            return;
        };
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                let c = ix + iy * self.dims[0];
                for &i in &self.items[self.start[c] as usize..self.start[c + 1] as usize] {
                    let [fx, fy] = self.first[i as usize];
                    // Reported from the first cell of the overlap only.
                    if ix == x0.max(fx as usize) && iy == y0.max(fy as usize) {
                        visit(i as usize);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Obstacle, Scene, Surface};
    use super::MIN_OBSTACLES;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    /// A scene of `n` mixed obstacles over a 40 m × 10 m area (small ones, and a few long
    /// boxes that span many cells), with a ground plane.
    fn mixed(n: usize, seed: u64) -> Scene {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut u = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let obstacles = (0..n)
            .map(|i| {
                let (x, y, z) = (40.0 * u() - 20.0, 10.0 * u() - 5.0, 3.0 * u());
                let r = 0.05 + 0.5 * u();
                match i % 4 {
                    0 => Obstacle::Sphere {
                        center: [x, y, z],
                        radius: r,
                    },
                    1 => Obstacle::Cylinder {
                        center: [x, y],
                        radius: r,
                        height: None,
                    },
                    2 => Obstacle::Cylinder {
                        center: [x, y],
                        radius: r,
                        height: Some([z, z + 1.0]),
                    },
                    _ => {
                        // Every eighth obstacle a long wall.
                        let w = 2.0 * r + if i % 8 == 3 { 12.0 * u() } else { 0.0 };
                        Obstacle::Box {
                            min: [x, y, z],
                            max: [x + w, y + 2.0 * r, z + 1.0],
                            rounding: 0.2 * r,
                        }
                    }
                }
            })
            .collect();
        Scene::new(obstacles, Some(0.0), 0.3).unwrap()
    }

    /// What `near` returns by a scan of every surface.
    fn scanned(scene: &Scene, p: &Vector3<f64>, k: usize, reach: f64) -> Vec<Surface> {
        let mut all: Vec<Surface> = scene.surfaces(p).filter(|s| s.clearance < reach).collect();
        all.sort_by(|a, b| {
            a.clearance
                .total_cmp(&b.clearance)
                .then(a.index.cmp(&b.index))
        });
        all.truncate(k);
        all
    }

    #[test]
    fn small_scenes_have_no_grid_and_large_ones_do() {
        assert!(!mixed(MIN_OBSTACLES - 1, 1).grid.is_built());
        assert!(mixed(MIN_OBSTACLES, 1).grid.is_built());
        // Equal scenes compare equal with their grids, and the grid is rebuilt on the way
        // back from serde.
        let a = mixed(300, 2);
        let json = serde_json::to_string(&a).unwrap();
        let b: Scene = serde_json::from_str(&json).unwrap();
        assert_eq!(a, b);
        assert!(b.grid.is_built());
        assert!(!json.contains("grid"));
    }

    proptest! {
        /// The grid gives exactly the scan's surfaces, in its order, for points inside, beside
        /// and far outside the scene, at any reach; and `in_reach` is `clearance < reach`.
        #[test]
        fn the_grid_answers_as_a_scan_of_every_surface(
            n in 16usize..400,
            seed in 0u64..1000,
            x in -40.0..40.0f64,
            y in -20.0..20.0f64,
            z in -1.0..5.0f64,
            reach in prop_oneof![Just(0.0), 0.0..3.0f64, Just(f64::INFINITY)],
            k in 1usize..12,
        ) {
            let scene = mixed(n, seed);
            let p = Vector3::new(x, y, z);
            let mut near = Vec::new();
            scene.near(&p, k, reach, &mut near);
            prop_assert_eq!(&near, &scanned(&scene, &p, k, reach));
            prop_assert_eq!(scene.in_reach(&p, reach), scene.clearance(&p) < reach);
            let scan = scene.surfaces(&p).min_by(|a, b| a.clearance.total_cmp(&b.clearance));
            prop_assert_eq!(scene.nearest(&p), scan);
        }

        /// Few obstacles and points far outside the scene: the nearest is found rings away,
        /// where a square's corners hold farther candidates than its sides.
        #[test]
        fn the_nearest_from_far_away_is_the_scans(
            n in 16usize..24,
            seed in 0u64..1000,
            x in -150.0..150.0f64,
            y in -150.0..150.0f64,
        ) {
            let scene = mixed(n, seed);
            let p = Vector3::new(x, y, 1.5);
            let scan = scene.surfaces(&p).filter(|s| s.index < n)
                .min_by(|a, b| a.clearance.total_cmp(&b.clearance));
            let ground_free = Scene::new(scene.obstacles().to_vec(), None, 0.3).unwrap();
            prop_assert_eq!(ground_free.nearest(&p), scan);
            let c = scan.map_or(f64::INFINITY, |s| s.clearance);
            prop_assert_eq!(scene.obstacle_clearance(&p), c);
        }
    }

    /// Points on the grid's edges and cell boundaries, and a point in the middle of a long
    /// wall that spans many cells (reported once).
    #[test]
    fn cell_boundaries_and_long_walls() {
        let scene = mixed(200, 7);
        let g = &scene.grid;
        let mut near = Vec::new();
        for ix in 0..=g.dims[0] {
            for iy in 0..=g.dims[1] {
                let x = g.origin[0] + ix as f64 * g.cell;
                let y = g.origin[1] + iy as f64 * g.cell;
                for reach in [0.0, 0.4, 1.5] {
                    let p = Vector3::new(x, y, 1.0);
                    scene.near(&p, usize::MAX, reach, &mut near);
                    assert_eq!(
                        near,
                        scanned(&scene, &p, usize::MAX, reach),
                        "{p:?} {reach}"
                    );
                }
            }
        }
        let wall = Obstacle::Box {
            min: [-20.0, -0.1, 0.0],
            max: [20.0, 0.1, 2.0],
            rounding: 0.0,
        };
        let mut obstacles = scene.obstacles().to_vec();
        obstacles.push(wall);
        let walled = Scene::new(obstacles, None, 0.3).unwrap();
        let p = Vector3::new(0.0, 0.5, 1.0);
        walled.near(&p, usize::MAX, 5.0, &mut near);
        let last = walled.obstacles().len() - 1;
        assert_eq!(near.iter().filter(|s| s.index == last).count(), 1);
        assert_eq!(near, scanned(&walled, &p, usize::MAX, 5.0));
    }
}
