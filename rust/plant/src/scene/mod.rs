//! Obstacle scenes: spheres, vertical cylinders (pillars), axis-aligned boxes and a ground
//! plane, with the vehicle's signed clearance to them and its gradient.
//!
//! The vehicle is a sphere of radius [`Scene::vehicle_radius`] around its centre of mass
//! (default [`DEFAULT_VEHICLE_RADIUS`]: the seed's arm length 0.25 m plus 0.05 m for the rotor
//! tips). Its **clearance** to a surface is the Euclidean signed distance from the centre of
//! mass to the surface minus that radius: positive when free, zero at contact, negative in
//! collision.
//!
//! Every obstacle is convex, so the exact Euclidean distance is continuously differentiable
//! outside it (its gradient is the unit vector from the nearest surface point), which is what
//! the NMPC linearises. Boxes may be rounded (`rounding` > 0) to make their curvature bounded as
//! well; inside an obstacle the distance is the (negative) distance to the nearest face.
//!
//! Generators ([`Scene::forest`], [`Scene::pillars_on`], [`Scene::gates`]) live in
//! [`generate`]; every scene is checked on construction and on deserialisation, so a `Scene`
//! value is always valid.

pub mod generate;
mod grid;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::error::{PlantError, Result};

pub use generate::{ForestSpec, GateSpec};

/// Default vehicle radius [m]: the seed's arm length (0.25 m) plus 0.05 m of rotor tip.
pub const DEFAULT_VEHICLE_RADIUS: f64 = 0.3;

/// One obstacle, in the inertial frame (z up) [m]. Serialised externally tagged
/// (`{"sphere": {"center": …, "radius": …}}`), so that binary formats without self-description
/// (postcard, in env snapshots) read it back; the Python bindings show it as a mapping with a
/// `kind` key.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Obstacle {
    /// A ball.
    Sphere {
        /// Centre [m].
        center: [f64; 3],
        /// Radius [m], > 0.
        radius: f64,
    },
    /// A vertical cylinder (a pillar) with axis through `center` = (x, y).
    Cylinder {
        /// Axis position (x, y) [m].
        center: [f64; 2],
        /// Radius [m], > 0.
        radius: f64,
        /// Height range `[z_min, z_max]` [m] (None: unbounded both ways).
        #[serde(default)]
        height: Option<[f64; 2]>,
    },
    /// An axis-aligned box `min ≤ p ≤ max`, its edges rounded by `rounding`.
    Box {
        /// Lower corner [m].
        min: [f64; 3],
        /// Upper corner [m], > `min` on every axis.
        max: [f64; 3],
        /// Radius of the rounded edges and corners [m], in `[0, half the smallest side]`.
        /// Default 0 (sharp box; its distance is still C¹ outside).
        #[serde(default)]
        rounding: f64,
    },
}

/// Signed distance [m] from `p` to the surface of `o` and its gradient (a unit vector).
fn obstacle_distance(o: &Obstacle, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
    match *o {
        Obstacle::Sphere { center, radius } => {
            let v = p - Vector3::from(center);
            let n = v.norm();
            let g = if n > 0.0 { v / n } else { Vector3::z() };
            (n - radius, g)
        }
        Obstacle::Cylinder {
            center,
            radius,
            height,
        } => {
            let (vx, vy) = (p.x - center[0], p.y - center[1]);
            let rho = vx.hypot(vy);
            let radial = if rho > 0.0 {
                Vector3::new(vx / rho, vy / rho, 0.0)
            } else {
                Vector3::x()
            };
            let q = rho - radius;
            let Some([z0, z1]) = height else {
                return (q, radial);
            };
            // Axial distance outside the slab (negative inside), and its direction.
            let (h, axial) = if z0 - p.z > p.z - z1 {
                (z0 - p.z, -Vector3::z())
            } else {
                (p.z - z1, Vector3::z())
            };
            if q > 0.0 && h > 0.0 {
                let d = q.hypot(h);
                (d, (radial * q + axial * h) / d)
            } else if q >= h {
                (q, radial)
            } else {
                (h, axial)
            }
        }
        Obstacle::Box { min, max, rounding } => {
            let mut out = Vector3::zeros();
            let (mut inside, mut inside_axis, mut inside_sign) = (f64::NEG_INFINITY, 2, 1.0);
            for i in 0..3 {
                let c = 0.5 * (min[i] + max[i]);
                let e = 0.5 * (max[i] - min[i]) - rounding;
                let v = p[i] - c;
                let sign = if v < 0.0 { -1.0 } else { 1.0 };
                let q = v.abs() - e;
                if q > 0.0 {
                    out[i] = sign * q;
                }
                if q > inside {
                    (inside, inside_axis, inside_sign) = (q, i, sign);
                }
            }
            let n = out.norm();
            if n > 0.0 {
                (n - rounding, out / n)
            } else {
                let mut g = Vector3::zeros();
                g[inside_axis] = inside_sign;
                (inside - rounding, g)
            }
        }
    }
}

impl Obstacle {
    /// Signed distance [m] from `p` to the obstacle's surface (negative inside) and its gradient
    /// with respect to `p` (a unit vector; at a point where the distance is not differentiable,
    /// one of its one-sided gradients).
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::scene::Obstacle;
    /// let pillar = Obstacle::Cylinder { center: [1.0, 0.0], radius: 0.2, height: None };
    /// let (d, g) = pillar.distance(&Vector3::new(0.0, 0.0, 5.0));
    /// approx::assert_abs_diff_eq!(d, 0.8, epsilon = 1e-12);
    /// approx::assert_abs_diff_eq!(g, -Vector3::x(), epsilon = 1e-12);
    /// ```
    pub fn distance(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        obstacle_distance(self, p)
    }

    /// Check every field; `at` names the obstacle in errors (`obstacles[3]`).
    fn validate(&self, at: &str) -> Result<()> {
        let field = |name: &str| format!("{at}.{name}");
        let finite = |name: &str, values: &[f64]| match values.iter().find(|v| !v.is_finite()) {
            Some(&v) => Err(PlantError::Obstacle {
                field: field(name),
                value: v,
                reason: "must be finite",
            }),
            None => Ok(()),
        };
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(PlantError::Obstacle {
                    field: field(name),
                    value: v,
                    reason: "must be finite and > 0",
                })
            }
        };
        match *self {
            Self::Sphere { center, radius } => {
                finite("center", &center)?;
                positive("radius", radius)
            }
            Self::Cylinder {
                center,
                radius,
                height,
            } => {
                finite("center", &center)?;
                positive("radius", radius)?;
                if let Some(h) = height {
                    finite("height", &h)?;
                    if h[1] <= h[0] {
                        return Err(PlantError::Obstacle {
                            field: field("height"),
                            value: h[1],
                            reason: "must be [z_min, z_max] with z_max > z_min",
                        });
                    }
                }
                Ok(())
            }
            Self::Box { min, max, rounding } => {
                finite("min", &min)?;
                finite("max", &max)?;
                if let Some(i) = (0..3).find(|&i| max[i] <= min[i]) {
                    return Err(PlantError::Obstacle {
                        field: field("max"),
                        value: max[i],
                        reason: "must exceed `min` on every axis",
                    });
                }
                let half = (0..3)
                    .map(|i| 0.5 * (max[i] - min[i]))
                    .fold(f64::INFINITY, f64::min);
                if !(rounding.is_finite() && (0.0..=half).contains(&rounding)) {
                    return Err(PlantError::Obstacle {
                        field: field("rounding"),
                        value: rounding,
                        reason: "must be in [0, half the box's smallest side]",
                    });
                }
                Ok(())
            }
        }
    }

    /// A point on or inside the obstacle closest to the origin of its shape (for printing and
    /// culling): its centre, or its axis at `z`.
    fn center_at(&self, z: f64) -> Vector3<f64> {
        match *self {
            Self::Sphere { center, .. } => Vector3::from(center),
            Self::Cylinder { center, height, .. } => {
                let z = height.map_or(z, |[a, b]| z.clamp(a, b));
                Vector3::new(center[0], center[1], z)
            }
            Self::Box { min, max, .. } => 0.5 * (Vector3::from(min) + Vector3::from(max)),
        }
    }
}

/// One surface of a scene, as the NMPC's constraints and the envs' observations see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// Index into [`Scene::obstacles`], or `obstacles().len()` for the ground plane.
    pub index: usize,
    /// Vehicle clearance [m] (signed distance minus the vehicle radius).
    pub clearance: f64,
    /// Gradient of the clearance with respect to the position (a unit vector).
    pub gradient: Vector3<f64>,
}

/// A set of obstacles, an optional ground plane and the vehicle's radius. Always valid.
///
/// ```
/// use nalgebra::Vector3;
/// use quadnmpc_plant::scene::{Obstacle, Scene};
/// let scene = Scene::new(
///     vec![Obstacle::Sphere { center: [2.0, 0.0, 1.0], radius: 0.5 }],
///     Some(0.0),
///     0.3,
/// )?;
/// let near = scene.nearest(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
/// approx::assert_abs_diff_eq!(near.clearance, 0.7, epsilon = 1e-12); // ground: 1 − 0.3
/// assert_eq!(near.index, 1); // the ground plane
/// # Ok::<(), quadnmpc_plant::PlantError>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SceneData", into = "SceneData")]
pub struct Scene {
    obstacles: Vec<Obstacle>,
    ground: Option<f64>,
    vehicle_radius: f64,
    /// The obstacles' footprints on a grid, for the queries bounded by a reach (derived).
    grid: grid::Grid,
}

/// The serde form of a [`Scene`] (checked into one by `TryFrom`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneData {
    /// The obstacles. Default none.
    pub obstacles: Vec<Obstacle>,
    /// Height of the ground plane [m] (None: no ground). Default None.
    pub ground: Option<f64>,
    /// Vehicle radius [m]. Default [`DEFAULT_VEHICLE_RADIUS`].
    pub vehicle_radius: f64,
}

impl Default for SceneData {
    fn default() -> Self {
        Self {
            obstacles: Vec::new(),
            ground: None,
            vehicle_radius: DEFAULT_VEHICLE_RADIUS,
        }
    }
}

impl TryFrom<SceneData> for Scene {
    type Error = PlantError;
    fn try_from(d: SceneData) -> Result<Self> {
        Scene::new(d.obstacles, d.ground, d.vehicle_radius)
    }
}

impl From<Scene> for SceneData {
    fn from(s: Scene) -> Self {
        Self {
            obstacles: s.obstacles,
            ground: s.ground,
            vehicle_radius: s.vehicle_radius,
        }
    }
}

impl Default for Scene {
    /// No obstacle, no ground, the default vehicle radius.
    fn default() -> Self {
        Self::assemble(Vec::new(), None, DEFAULT_VEHICLE_RADIUS)
    }
}

impl std::fmt::Display for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let count = |k: fn(&Obstacle) -> bool| self.obstacles.iter().filter(|o| k(o)).count();
        write!(
            f,
            "Scene({} spheres, {} cylinders, {} boxes, ground {}, vehicle radius {} m)",
            count(|o| matches!(o, Obstacle::Sphere { .. })),
            count(|o| matches!(o, Obstacle::Cylinder { .. })),
            count(|o| matches!(o, Obstacle::Box { .. })),
            self.ground
                .map_or_else(|| "none".to_string(), |g| format!("z = {g} m")),
            self.vehicle_radius
        )
    }
}

impl Scene {
    /// A checked scene: every obstacle's fields finite, radii and sides positive, box roundings
    /// in range, the ground height finite and the vehicle radius finite and `>= 0`. Errors name
    /// the field (`obstacles[2].radius`).
    pub fn new(obstacles: Vec<Obstacle>, ground: Option<f64>, vehicle_radius: f64) -> Result<Self> {
        for (i, o) in obstacles.iter().enumerate() {
            o.validate(&format!("obstacles[{i}]"))?;
        }
        if let Some(g) = ground.filter(|g| !g.is_finite()) {
            return Err(PlantError::Obstacle {
                field: "ground".into(),
                value: g,
                reason: "must be finite",
            });
        }
        if !(vehicle_radius.is_finite() && vehicle_radius >= 0.0) {
            return Err(PlantError::Obstacle {
                field: "vehicle_radius".into(),
                value: vehicle_radius,
                reason: "must be finite and >= 0",
            });
        }
        Ok(Self::assemble(obstacles, ground, vehicle_radius))
    }

    /// The scene of checked fields, with its grid.
    fn assemble(obstacles: Vec<Obstacle>, ground: Option<f64>, vehicle_radius: f64) -> Self {
        Self {
            grid: grid::Grid::new(&obstacles),
            obstacles,
            ground,
            vehicle_radius,
        }
    }

    /// The obstacles.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Height of the ground plane [m], if any.
    pub fn ground(&self) -> Option<f64> {
        self.ground
    }

    /// Vehicle radius [m].
    pub fn vehicle_radius(&self) -> f64 {
        self.vehicle_radius
    }

    /// Number of surfaces: the obstacles, plus one for the ground plane.
    pub fn surface_count(&self) -> usize {
        self.obstacles.len() + usize::from(self.ground.is_some())
    }

    /// No obstacle and no ground.
    pub fn is_empty(&self) -> bool {
        self.surface_count() == 0
    }

    /// The same scene with `other`'s obstacles added (its ground if this one has none; this
    /// scene's vehicle radius).
    pub fn merged(&self, other: &Scene) -> Scene {
        let mut obstacles = self.obstacles.clone();
        obstacles.extend_from_slice(&other.obstacles);
        Scene::assemble(obstacles, self.ground.or(other.ground), self.vehicle_radius)
    }

    /// Surface `index` ([`Surface::index`]) seen from position `p` [m].
    ///
    /// # Panics
    /// If `index >= self.surface_count()`.
    pub fn surface(&self, index: usize, p: &Vector3<f64>) -> Surface {
        let (d, gradient) = match self.obstacles.get(index) {
            Some(o) => obstacle_distance(o, p),
            None => {
                let g = self.ground.expect("surface index in range");
                (p.z - g, Vector3::z())
            }
        };
        Surface {
            index,
            clearance: d - self.vehicle_radius,
            gradient,
        }
    }

    /// Every surface seen from `p`, in index order.
    pub fn surfaces<'a>(&'a self, p: &'a Vector3<f64>) -> impl Iterator<Item = Surface> + 'a {
        (0..self.surface_count()).map(move |i| self.surface(i, p))
    }

    /// The surface with the smallest clearance from `p` (None for an empty scene; ties: the
    /// lowest index). Scenes of many obstacles search their grid outwards from `p`.
    pub fn nearest(&self, p: &Vector3<f64>) -> Option<Surface> {
        self.nearest_of(p, true)
    }

    /// [`Self::nearest`] among the obstacles, and the ground plane if `ground`.
    fn nearest_of(&self, p: &Vector3<f64>, ground: bool) -> Option<Surface> {
        let better = |a: &Surface, b: &Surface| {
            a.clearance
                .total_cmp(&b.clearance)
                .then(a.index.cmp(&b.index))
                .is_lt()
        };
        let mut best: Option<Surface> = None;
        let mut offer = |s: Surface| {
            if best.as_ref().is_none_or(|b| better(&s, b)) {
                best = Some(s);
            }
        };
        let with_ground = ground && self.ground.is_some();
        if !(self.grid.is_built() && p.iter().all(|v| v.is_finite())) {
            let count = self.obstacles.len() + usize::from(with_ground);
            (0..count).for_each(|i| offer(self.surface(i, p)));
            return best;
        }
        if with_ground {
            offer(self.surface(self.obstacles.len(), p));
        }
        // Every obstacle within `d` of `p` is among the candidates of half-width `d`: once the
        // best so far is that near, no other can be nearer; a square past every cell holds
        // them all.
        let mut d = self.grid.cell();
        loop {
            let mut found: Option<Surface> = None;
            self.grid.candidates(p, d, |i| {
                let s = self.surface(i, p);
                if found.as_ref().is_none_or(|b| better(&s, b)) {
                    found = Some(s);
                }
            });
            let done = found
                .as_ref()
                .is_some_and(|s| s.clearance + self.vehicle_radius <= d)
                || d >= self.grid.reach_all(p);
            if done {
                if let Some(s) = found {
                    offer(s);
                }
                return best;
            }
            d *= 2.0;
        }
    }

    /// Clearance [m] from `p` to the nearest surface (+∞ for an empty scene).
    pub fn clearance(&self, p: &Vector3<f64>) -> f64 {
        self.nearest(p).map_or(f64::INFINITY, |s| s.clearance)
    }

    /// Clearance [m] from `p` to the nearest obstacle, the ground plane left out (+∞ without
    /// obstacles).
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::scene::{Obstacle, Scene};
    /// let ball = Obstacle::Sphere { center: [2.0, 0.0, 1.0], radius: 0.5 };
    /// let scene = Scene::new(vec![ball], Some(0.0), 0.3)?;
    /// let p = Vector3::new(0.0, 0.0, 0.4);
    /// approx::assert_abs_diff_eq!(scene.clearance(&p), 0.1, epsilon = 1e-12); // the ground
    /// let to_ball = (4.0f64 + 0.36).sqrt() - 0.5 - 0.3;
    /// approx::assert_abs_diff_eq!(scene.obstacle_clearance(&p), to_ball, epsilon = 1e-12);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn obstacle_clearance(&self, p: &Vector3<f64>) -> f64 {
        self.nearest_of(p, false)
            .map_or(f64::INFINITY, |s| s.clearance)
    }

    /// The at most `k` surfaces nearest to `p` whose clearance is below `reach` [m], nearest
    /// first (ties by index), written into `out` (cleared first; no allocation once `out` has
    /// room for the scene's surfaces).
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::scene::{Obstacle, Scene};
    /// let ball = |x: f64| Obstacle::Sphere { center: [x, 0.0, 0.0], radius: 0.1 };
    /// let scene = Scene::new(vec![ball(3.0), ball(1.0), ball(2.0)], None, 0.0)?;
    /// let mut near = Vec::new();
    /// scene.near(&Vector3::zeros(), 2, 2.5, &mut near);
    /// assert_eq!(near.iter().map(|s| s.index).collect::<Vec<_>>(), [1, 2]);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    ///
    /// Scenes of many obstacles answer from a grid of their footprints (the same surfaces as a
    /// scan of all of them, in the same order), so that the cost grows with the surfaces in
    /// reach rather than with the scene.
    pub fn near(&self, p: &Vector3<f64>, k: usize, reach: f64, out: &mut Vec<Surface>) {
        out.clear();
        self.within(p, reach, |s| out.push(s));
        out.sort_unstable_by(|a, b| {
            a.clearance
                .total_cmp(&b.clearance)
                .then(a.index.cmp(&b.index))
        });
        out.truncate(k);
    }

    /// Whether some surface's clearance from `p` is below `reach` [m] (`clearance(p) < reach`,
    /// from the grid for scenes of many obstacles).
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::scene::{Obstacle, Scene};
    /// let ball = Obstacle::Sphere { center: [2.0, 0.0, 0.0], radius: 0.5 };
    /// let scene = Scene::new(vec![ball], None, 0.3)?;
    /// assert!(scene.in_reach(&Vector3::zeros(), 1.5)); // clearance 1.2
    /// assert!(!scene.in_reach(&Vector3::zeros(), 1.0));
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn in_reach(&self, p: &Vector3<f64>, reach: f64) -> bool {
        let mut found = false;
        self.within(p, reach, |_| found = true);
        found
    }

    /// Call `visit` for every surface whose clearance from `p` is below `reach`, the obstacles
    /// from the grid when there is one and `reach` is finite (in no particular order).
    fn within(&self, p: &Vector3<f64>, reach: f64, mut visit: impl FnMut(Surface)) {
        let mut consider = |i: usize| {
            let s = self.surface(i, p);
            if s.clearance < reach {
                visit(s);
            }
        };
        if self.grid.is_built() && reach.is_finite() {
            self.grid
                .candidates(p, reach + self.vehicle_radius, &mut consider);
        } else {
            (0..self.obstacles.len()).for_each(&mut consider);
        }
        if self.ground.is_some() {
            consider(self.obstacles.len());
        }
    }

    /// Refuse a start position in collision: `Err` naming `what` if the clearance from `p` is
    /// negative.
    pub fn check_free(&self, p: &Vector3<f64>, what: &'static str) -> Result<()> {
        match self.nearest(p).filter(|s| s.clearance < 0.0) {
            Some(s) => Err(PlantError::InvalidParameter {
                name: what,
                value: s.clearance,
                reason: "is inside an obstacle (negative clearance)",
            }),
            None => Ok(()),
        }
    }

    /// The representative point of obstacle `i` at height `z` (its centre, or its axis at `z`).
    pub fn obstacle_point(&self, i: usize, z: f64) -> Option<Vector3<f64>> {
        self.obstacles.get(i).map(|o| o.center_at(z))
    }
}

/// Safety metrics of a flight among obstacles: how often and how deep it went inside a surface
/// or its margin. Defined once here; the benchmarks and the envs read them from here.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafetyMetrics {
    /// Samples of the flight [-].
    pub samples: usize,
    /// Samples in collision (clearance < 0) [-].
    pub collision_samples: usize,
    /// Any sample in collision.
    pub collided: bool,
    /// Samples inside the margin (clearance < margin) [-].
    pub violation_samples: usize,
    /// Deepest intrusion into the margin, `max(0, margin − clearance)` over the samples [m].
    pub max_violation_depth_m: f64,
    /// Smallest clearance over the samples [m] (+∞ for an empty scene).
    pub min_clearance_m: f64,
}

impl Scene {
    /// [`SafetyMetrics`] of the positions `positions` [m] (one per sample, e.g. every control
    /// step or a finer re-simulation) against the margin `margin` [m].
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::scene::{Obstacle, Scene};
    /// let wall = Obstacle::Box { min: [1.05, -5.0, 0.0], max: [2.0, 5.0, 5.0], rounding: 0.0 };
    /// let scene = Scene::new(vec![wall], None, 0.3)?;
    /// // Towards the wall's face at x = 1.05, up to x = 0.5, then up to x = 0.8.
    /// let path = |n: u32| (0..=n).map(|i| Vector3::new(0.1 * i as f64, 0.0, 1.0)).collect::<Vec<_>>();
    /// let near = scene.safety(&path(5), 0.1);
    /// assert!(!near.collided && near.violation_samples == 0);
    /// approx::assert_abs_diff_eq!(near.min_clearance_m, 0.25, epsilon = 1e-12);
    /// let into = scene.safety(&path(8), 0.1);
    /// // Clearance 0.05 m at x = 0.7 (inside the margin), −0.05 m at x = 0.8 (collision).
    /// assert_eq!((into.collision_samples, into.violation_samples), (1, 2));
    /// approx::assert_abs_diff_eq!(into.max_violation_depth_m, 0.15, epsilon = 1e-12);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn safety(&self, positions: &[Vector3<f64>], margin: f64) -> SafetyMetrics {
        let mut m = SafetyMetrics {
            samples: positions.len(),
            collision_samples: 0,
            collided: false,
            violation_samples: 0,
            max_violation_depth_m: 0.0,
            min_clearance_m: f64::INFINITY,
        };
        for p in positions {
            let c = self.clearance(p);
            m.min_clearance_m = m.min_clearance_m.min(c);
            if c < 0.0 {
                m.collision_samples += 1;
            }
            if c < margin {
                m.violation_samples += 1;
                m.max_violation_depth_m = m.max_violation_depth_m.max(margin - c);
            }
        }
        m.collided = m.collision_samples > 0;
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    fn shapes() -> Vec<Obstacle> {
        vec![
            Obstacle::Sphere {
                center: [1.0, -0.5, 1.2],
                radius: 0.4,
            },
            Obstacle::Cylinder {
                center: [-1.0, 0.5],
                radius: 0.3,
                height: None,
            },
            Obstacle::Cylinder {
                center: [0.5, 1.5],
                radius: 0.25,
                height: Some([0.0, 2.0]),
            },
            Obstacle::Box {
                min: [2.0, 1.0, 0.0],
                max: [3.0, 1.5, 2.5],
                rounding: 0.0,
            },
            Obstacle::Box {
                min: [-3.0, -2.0, 0.5],
                max: [-2.0, -1.0, 1.5],
                rounding: 0.2,
            },
        ]
    }

    proptest! {
        /// Away from non-smooth points, the gradient is the central difference of the distance
        /// and has unit length.
        #[test]
        fn gradient_is_the_derivative(x in -4.0..4.0f64, y in -3.0..3.0f64, z in -1.0..3.5f64) {
            let p = Vector3::new(x, y, z);
            for o in shapes() {
                let (d, g) = o.distance(&p);
                assert_abs_diff_eq!(g.norm(), 1.0, epsilon = 1e-12);
                if d < 0.02 {
                    continue; // inside: the medial axis is not smooth
                }
                let h = 1e-6;
                for i in 0..3 {
                    let mut e = Vector3::zeros();
                    e[i] = h;
                    let fd = (o.distance(&(p + e)).0 - o.distance(&(p - e)).0) / (2.0 * h);
                    prop_assert!((fd - g[i]).abs() < 1e-5, "{o:?} at {p:?}: {fd} vs {}", g[i]);
                }
            }
        }

        /// The distance is 1-Lipschitz and exact: moving along −gradient by d reaches the surface.
        #[test]
        fn stepping_down_the_gradient_reaches_the_surface(
            x in -4.0..4.0f64, y in -3.0..3.0f64, z in -1.0..3.5f64,
        ) {
            let p = Vector3::new(x, y, z);
            for o in shapes() {
                let (d, g) = o.distance(&p);
                if d > 0.0 {
                    let (on, _) = o.distance(&(p - g * d));
                    prop_assert!(on.abs() < 1e-9, "{o:?} from {p:?}: {on}");
                }
            }
        }
    }

    #[test]
    fn known_distances() {
        let s = shapes();
        // Sphere: from its centre + 1 m on x.
        assert_abs_diff_eq!(s[0].distance(&Vector3::new(2.0, -0.5, 1.2)).0, 0.6);
        // Capped cylinder: above the top edge diagonally (0.3, 0.4) outside.
        let p = Vector3::new(0.5 + 0.25 + 0.3, 1.5, 2.4);
        assert_abs_diff_eq!(s[2].distance(&p).0, 0.5, epsilon = 1e-12);
        // Inside the capped cylinder, nearer the top than the side.
        let (d, g) = s[2].distance(&Vector3::new(0.5, 1.5, 1.9));
        assert_abs_diff_eq!(d, -0.1, epsilon = 1e-12);
        assert_abs_diff_eq!(g, Vector3::z(), epsilon = 1e-12);
        // Box: from the corner (3, 1.5, 2.5) out by (1, 2, 2) → 3.
        assert_abs_diff_eq!(s[3].distance(&Vector3::new(4.0, 3.5, 4.5)).0, 3.0);
        // Inside the box, 0.1 below the top face.
        let (d, g) = s[3].distance(&Vector3::new(2.5, 1.25, 2.4));
        assert_abs_diff_eq!(d, -0.1, epsilon = 1e-12);
        assert_abs_diff_eq!(g, Vector3::z(), epsilon = 1e-12);
        // Rounded box: facing a face the rounding does not change the distance...
        assert_abs_diff_eq!(
            s[4].distance(&Vector3::new(-1.0, -1.5, 1.0)).0,
            1.0,
            epsilon = 1e-12
        );
        // ...at a corner it cuts it to |(1,1,1)·(d + ρ)| − ρ.
        let c = Vector3::new(-2.0 + 1.0, -1.0 + 1.0, 1.5 + 1.0);
        let want = (3.0f64 * 1.2 * 1.2).sqrt() - 0.2;
        assert_abs_diff_eq!(s[4].distance(&c).0, want, epsilon = 1e-12);
    }

    #[test]
    fn bad_fields_are_named() {
        let bad = |o: Obstacle| Scene::new(vec![shapes()[0], o], None, 0.3).unwrap_err();
        let e = bad(Obstacle::Sphere {
            center: [0.0, f64::NAN, 0.0],
            radius: 1.0,
        });
        assert!(e.to_string().contains("obstacles[1].center"), "{e}");
        let e = bad(Obstacle::Cylinder {
            center: [0.0; 2],
            radius: -0.1,
            height: None,
        });
        assert!(e.to_string().contains("obstacles[1].radius"), "{e}");
        let e = bad(Obstacle::Box {
            min: [0.0; 3],
            max: [1.0, 0.0, 1.0],
            rounding: 0.0,
        });
        assert!(e.to_string().contains("obstacles[1].max"), "{e}");
        let e = bad(Obstacle::Box {
            min: [0.0; 3],
            max: [1.0; 3],
            rounding: 0.6,
        });
        assert!(e.to_string().contains("obstacles[1].rounding"), "{e}");
        let e = Scene::new(vec![], Some(f64::INFINITY), 0.3).unwrap_err();
        assert!(e.to_string().contains("ground"), "{e}");
        let e = Scene::new(vec![], None, -1.0).unwrap_err();
        assert!(e.to_string().contains("vehicle_radius"), "{e}");
    }

    #[test]
    fn deserialising_checks_the_scene() {
        let good = Scene::new(shapes(), Some(0.0), 0.3).unwrap();
        let json = serde_json::to_string(&good).unwrap();
        assert_eq!(serde_json::from_str::<Scene>(&json).unwrap(), good);
        let bad = json.replace("0.4", "-0.4");
        let e = serde_json::from_str::<Scene>(&bad).unwrap_err();
        assert!(e.to_string().contains("obstacles[0].radius"), "{e}");
    }

    #[test]
    fn near_culls_and_orders() {
        let scene = Scene::new(shapes(), Some(0.0), 0.3).unwrap();
        let p = Vector3::new(0.0, 0.0, 1.0);
        let all: Vec<Surface> = scene.surfaces(&p).collect();
        let mut near = Vec::new();
        scene.near(&p, 3, 1.0, &mut near);
        let mut want: Vec<Surface> = all.iter().copied().filter(|s| s.clearance < 1.0).collect();
        want.sort_by(|a, b| a.clearance.total_cmp(&b.clearance));
        want.truncate(3);
        assert_eq!(near, want);
        assert!(!near.is_empty());
        assert_eq!(scene.nearest(&p), Some(near[0]));
        assert!(scene.check_free(&p, "start").is_ok());
        assert!(scene
            .check_free(&Vector3::new(1.0, -0.5, 1.2), "start")
            .is_err());
    }
}
