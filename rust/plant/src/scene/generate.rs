//! Seeded scene generators: a pillar forest across a task's path, pillars on the path itself,
//! and a gate sequence. Same seed and arguments, same scene (xoshiro256++ seeded by SplitMix64,
//! as [`crate::Reference::random`]).

use nalgebra::Vector2;
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::{Obstacle, Scene, DEFAULT_VEHICLE_RADIUS};
use crate::error::{PlantError, Result};
use crate::reference::Reference;

/// Uniform draws in `[0, 1)` from a seed.
struct Unit(rand_xoshiro::Xoshiro256PlusPlus);

impl Unit {
    fn new(seed: u64) -> Self {
        Self(rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed))
    }
    fn next(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    fn between(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

/// Draw attempts per requested pillar before a generator gives up on the rest.
const ATTEMPTS_PER_PILLAR: usize = 200;

/// How [`Scene::forest`] and [`Scene::pillars_on`] place pillars (unbounded vertical cylinders).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ForestSpec {
    /// Pillars wanted (fewer if they do not fit after `count`·200 draws). Default 20.
    pub count: usize,
    /// Times of the reference the pillars are placed along, `[t_first, t_last]` [s].
    /// Default [2, 20].
    pub span: [f64; 2],
    /// Largest lateral offset of a pillar's axis from the path, across its horizontal tangent
    /// [m] (0: on the path). Default 1.5.
    pub band: f64,
    /// Pillar radius range `[min, max]` [m]. Default [0.15, 0.35].
    pub radius: [f64; 2],
    /// Smallest free gap between two pillars' surfaces [m] (keep it above twice the vehicle
    /// radius plus the NMPC's margin, so that every gap can be flown). Default 1.0.
    pub gap: f64,
    /// Smallest free distance from a pillar's surface to the reference's start and end
    /// positions (at the span's ends' outer times 0 and `span[1]`) [m]. Default 1.0.
    pub keep_out: f64,
    /// Height of the ground plane [m] (None: none). Default Some(0).
    pub ground: Option<f64>,
    /// Vehicle radius [m]. Default [`DEFAULT_VEHICLE_RADIUS`].
    pub vehicle_radius: f64,
}

impl Default for ForestSpec {
    fn default() -> Self {
        Self {
            count: 20,
            span: [2.0, 20.0],
            band: 1.5,
            radius: [0.15, 0.35],
            gap: 1.0,
            keep_out: 1.0,
            ground: Some(0.0),
            vehicle_radius: DEFAULT_VEHICLE_RADIUS,
        }
    }
}

impl ForestSpec {
    /// Every field finite; `span` increasing and `>= 0`; `band`, `gap`, `keep_out` `>= 0`;
    /// `0 < radius[0] <= radius[1]`; at most 10 000 pillars.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, value: f64, reason: &'static str| {
            Err(PlantError::Obstacle {
                field: name.to_string(),
                value,
                reason,
            })
        };
        if self.count > 10_000 {
            return bad("count", self.count as f64, "must be at most 10000");
        }
        let [t0, t1] = self.span;
        if !(t0.is_finite() && t1.is_finite() && t0 >= 0.0 && t1 > t0) {
            return bad(
                "span",
                t1,
                "must be [t_first, t_last], finite, 0 <= t_first < t_last",
            );
        }
        for (name, v) in [
            ("band", self.band),
            ("gap", self.gap),
            ("keep_out", self.keep_out),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v, "must be finite and >= 0");
            }
        }
        let [r0, r1] = self.radius;
        if !(r0.is_finite() && r1.is_finite() && r0 > 0.0 && r1 >= r0) {
            return bad("radius", r0, "must be [min, max], finite, 0 < min <= max");
        }
        Ok(())
    }
}

/// Horizontal position of the reference at `t`, and the unit normal to its horizontal tangent
/// (the x axis' normal where the path is vertical or at rest).
fn path_frame(reference: &Reference, t: f64) -> (Vector2<f64>, Vector2<f64>) {
    let s = reference.sample(t);
    let v = Vector2::new(s.velocity.x, s.velocity.y);
    let tangent = if v.norm() > 1e-9 {
        v.normalize()
    } else {
        Vector2::x()
    };
    (
        Vector2::new(s.position.x, s.position.y),
        Vector2::new(-tangent.y, tangent.x),
    )
}

impl Scene {
    /// A pillar forest across the path of `reference`: pillars at random times of `spec.span`,
    /// offset across the path by up to `spec.band`, with random radii, at least `spec.gap`
    /// apart and `spec.keep_out` from the start and end positions. Same seed, same forest.
    ///
    /// ```
    /// use quadnmpc_plant::scene::{ForestSpec, Scene};
    /// use quadnmpc_plant::Reference;
    /// let line = Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 20.0)?;
    /// let a = Scene::forest(&line, &ForestSpec::default(), 7)?;
    /// assert_eq!(a, Scene::forest(&line, &ForestSpec::default(), 7)?);
    /// assert_eq!(a.obstacles().len(), 20);
    /// assert!(a.check_free(&nalgebra::Vector3::new(0.0, 0.0, 1.0), "start").is_ok());
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn forest(reference: &Reference, spec: &ForestSpec, seed: u64) -> Result<Scene> {
        spec.validate()?;
        let mut rng = Unit::new(seed);
        let [t0, t1] = spec.span;
        let ends = [path_frame(reference, 0.0).0, path_frame(reference, t1).0];
        let mut pillars: Vec<(Vector2<f64>, f64)> = Vec::with_capacity(spec.count);
        for _ in 0..spec.count * ATTEMPTS_PER_PILLAR {
            if pillars.len() == spec.count {
                break;
            }
            let t = rng.between(t0, t1);
            let offset = spec.band * (2.0 * rng.next() - 1.0);
            let r = rng.between(spec.radius[0], spec.radius[1]);
            let (p, n) = path_frame(reference, t);
            let c = p + n * offset;
            let clear_of_ends = ends.iter().all(|e| (c - e).norm() - r >= spec.keep_out);
            let clear_of_pillars = pillars
                .iter()
                .all(|(cj, rj)| (c - cj).norm() - r - rj >= spec.gap);
            if clear_of_ends && clear_of_pillars {
                pillars.push((c, r));
            }
        }
        let obstacles = pillars
            .into_iter()
            .map(|(c, radius)| Obstacle::Cylinder {
                center: [c.x, c.y],
                radius,
                height: None,
            })
            .collect();
        Scene::new(obstacles, spec.ground, spec.vehicle_radius)
    }

    /// Pillars of radius `radius` [m] standing on the path of `reference` at `times` [s]: the
    /// reference itself passes through them, so a controller must leave it and come back.
    ///
    /// ```
    /// use quadnmpc_plant::scene::Scene;
    /// use quadnmpc_plant::Reference;
    /// let scene = Scene::pillars_on(&Reference::Figure8, &[1.2, 4.4], 0.2, Some(0.0), 0.3)?;
    /// let on_path = Reference::Figure8.sample(1.2).position;
    /// assert!(scene.clearance(&on_path) < 0.0);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn pillars_on(
        reference: &Reference,
        times: &[f64],
        radius: f64,
        ground: Option<f64>,
        vehicle_radius: f64,
    ) -> Result<Scene> {
        if let Some(t) = times.iter().find(|t| !t.is_finite()) {
            return Err(PlantError::Obstacle {
                field: "times".into(),
                value: *t,
                reason: "must be finite",
            });
        }
        let obstacles = times
            .iter()
            .map(|&t| {
                let (c, _) = path_frame(reference, t);
                Obstacle::Cylinder {
                    center: [c.x, c.y],
                    radius,
                    height: None,
                }
            })
            .collect();
        Scene::new(obstacles, ground, vehicle_radius)
    }

    /// `count` pillars of radius `radius` on the path of `reference` at random times of
    /// `span` [s], at least `gap` apart (surface to surface) and `keep_out` from the position
    /// at time 0 [m]. Same seed, same pillars.
    #[allow(clippy::too_many_arguments)]
    pub fn random_pillars_on(
        reference: &Reference,
        count: usize,
        span: [f64; 2],
        radius: f64,
        gap: f64,
        keep_out: f64,
        ground: Option<f64>,
        vehicle_radius: f64,
        seed: u64,
    ) -> Result<Scene> {
        let spec = ForestSpec {
            count,
            span,
            band: 0.0,
            radius: [radius, radius],
            gap,
            keep_out,
            ground,
            vehicle_radius,
        };
        spec.validate()?;
        let mut rng = Unit::new(seed);
        let start = path_frame(reference, 0.0).0;
        let mut times: Vec<f64> = Vec::with_capacity(count);
        let mut centres: Vec<Vector2<f64>> = Vec::with_capacity(count);
        for _ in 0..count * ATTEMPTS_PER_PILLAR {
            if times.len() == count {
                break;
            }
            let t = rng.between(span[0], span[1]);
            let c = path_frame(reference, t).0;
            if (c - start).norm() - radius >= keep_out
                && centres
                    .iter()
                    .all(|cj| (c - cj).norm() - 2.0 * radius >= gap)
            {
                times.push(t);
                centres.push(c);
            }
        }
        Scene::pillars_on(reference, &times, radius, ground, vehicle_radius)
    }

    /// A gate at each of `times` [s] on the path of `reference`: a rectangular frame of four
    /// boxes centred on the reference's position, facing the horizontal axis (x or y) nearest
    /// to its direction of travel there.
    ///
    /// ```
    /// use nalgebra::Vector3;
    /// use quadnmpc_plant::scene::{GateSpec, Scene};
    /// use quadnmpc_plant::Reference;
    /// let line = Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 10.0)?;
    /// let gates = Scene::gates(&line, &[3.0, 6.0], &GateSpec::default())?;
    /// assert_eq!(gates.obstacles().len(), 8);
    /// // Through the middle of the gate the clearance is half the opening minus the vehicle.
    /// let c = gates.clearance(&Vector3::new(3.0, 0.0, 1.0));
    /// approx::assert_abs_diff_eq!(c, 0.5 - 0.3, epsilon = 1e-12);
    /// # Ok::<(), quadnmpc_plant::PlantError>(())
    /// ```
    pub fn gates(reference: &Reference, times: &[f64], spec: &GateSpec) -> Result<Scene> {
        spec.validate()?;
        let mut obstacles = Vec::with_capacity(4 * times.len());
        for &t in times {
            if !t.is_finite() {
                return Err(PlantError::Obstacle {
                    field: "times".into(),
                    value: t,
                    reason: "must be finite",
                });
            }
            let s = reference.sample(t);
            let c = s.position;
            // Facing axis: the horizontal axis of largest travel; across: the other one.
            let (along, across) = if s.velocity.x.abs() >= s.velocity.y.abs() {
                (0, 1)
            } else {
                (1, 0)
            };
            let (hw, hh, f, hd) = (
                0.5 * spec.width,
                0.5 * spec.height,
                spec.frame,
                0.5 * spec.depth,
            );
            let floor = spec.ground.unwrap_or(c.z - hh - f);
            let mut frame_box = |a: [f64; 2], z: [f64; 2]| {
                let mut min = [0.0; 3];
                let mut max = [0.0; 3];
                (min[along], max[along]) = (c[along] - hd, c[along] + hd);
                (min[across], max[across]) = (c[across] + a[0], c[across] + a[1]);
                (min[2], max[2]) = (z[0], z[1]);
                obstacles.push(Obstacle::Box {
                    min,
                    max,
                    rounding: 0.0,
                });
            };
            let top = c.z + hh + f;
            // Posts from the floor to the top of the frame; lintel; sill if above the floor.
            frame_box([-hw - f, -hw], [floor.min(c.z - hh), top]);
            frame_box([hw, hw + f], [floor.min(c.z - hh), top]);
            frame_box([-hw, hw], [c.z + hh, top]);
            if c.z - hh - f > floor {
                frame_box([-hw, hw], [c.z - hh - f, c.z - hh]);
            } else {
                frame_box([-hw, hw], [floor - f, c.z - hh]);
            }
        }
        Scene::new(obstacles, spec.ground, spec.vehicle_radius)
    }
}

/// The frames of [`Scene::gates`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateSpec {
    /// Opening width [m]. Default 1.0.
    pub width: f64,
    /// Opening height [m]. Default 1.0.
    pub height: f64,
    /// Frame bar thickness in the gate's plane [m]. Default 0.1.
    pub frame: f64,
    /// Frame depth along the direction of travel [m]. Default 0.1.
    pub depth: f64,
    /// Height of the ground plane [m]; the posts stand on it (None: no ground, the posts
    /// end at the sill). Default Some(0).
    pub ground: Option<f64>,
    /// Vehicle radius [m]. Default [`DEFAULT_VEHICLE_RADIUS`].
    pub vehicle_radius: f64,
}

impl Default for GateSpec {
    fn default() -> Self {
        Self {
            width: 1.0,
            height: 1.0,
            frame: 0.1,
            depth: 0.1,
            ground: Some(0.0),
            vehicle_radius: DEFAULT_VEHICLE_RADIUS,
        }
    }
}

impl GateSpec {
    /// Every size finite and `> 0`.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("width", self.width),
            ("height", self.height),
            ("frame", self.frame),
            ("depth", self.depth),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(PlantError::Obstacle {
                    field: name.into(),
                    value: v,
                    reason: "must be finite and > 0",
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// The axis of a pillar at height `z`.
    fn pillar_axis(o: &Obstacle, z: f64) -> Option<Vector3<f64>> {
        match *o {
            Obstacle::Cylinder { center, .. } => Some(Vector3::new(center[0], center[1], z)),
            _ => None,
        }
    }

    fn line() -> Reference {
        Reference::line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 20.0).unwrap()
    }

    #[test]
    fn forest_keeps_its_gaps_and_the_ends_free() {
        let spec = ForestSpec::default();
        for seed in 0..20 {
            let scene = Scene::forest(&line(), &spec, seed).unwrap();
            let o = scene.obstacles();
            assert_eq!(o.len(), spec.count, "seed {seed}");
            for (i, a) in o.iter().enumerate() {
                let Obstacle::Cylinder {
                    center: ca,
                    radius: ra,
                    ..
                } = *a
                else {
                    panic!("forest of pillars");
                };
                assert!(ca[1].abs() <= spec.band + 1e-12);
                assert!((spec.radius[0]..=spec.radius[1]).contains(&ra));
                for b in &o[i + 1..] {
                    let Obstacle::Cylinder {
                        center: cb,
                        radius: rb,
                        ..
                    } = *b
                    else {
                        panic!("forest of pillars");
                    };
                    let gap = (ca[0] - cb[0]).hypot(ca[1] - cb[1]) - ra - rb;
                    assert!(gap >= spec.gap, "seed {seed}: gap {gap}");
                }
            }
            for end in [[0.0, 0.0, 1.0], [20.0, 0.0, 1.0]] {
                let c = scene.clearance(&Vector3::from(end)) + spec.vehicle_radius;
                assert!(c >= spec.keep_out.min(1.0) - 1e-12, "seed {seed}: {c}");
            }
        }
        assert_ne!(
            Scene::forest(&line(), &spec, 1).unwrap(),
            Scene::forest(&line(), &spec, 2).unwrap()
        );
    }

    #[test]
    fn random_pillars_stand_on_the_path() {
        let scene = Scene::random_pillars_on(
            &Reference::Figure8,
            2,
            [0.5, 6.0],
            0.1,
            0.5,
            0.5,
            Some(0.0),
            0.3,
            3,
        )
        .unwrap();
        assert_eq!(scene.obstacles().len(), 2);
        // Every pillar's axis is on the figure-8's horizontal path.
        for o in scene.obstacles() {
            let axis = pillar_axis(o, 1.0).unwrap();
            let on = (0..6000)
                .map(|i| {
                    let p = Reference::Figure8.sample(i as f64 * 1e-3 * 6.3).position;
                    (p - axis).norm()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(on < 2e-3, "{on}");
        }
        assert!(scene
            .check_free(&Vector3::new(0.0, 0.0, 1.0), "start")
            .is_ok());
    }

    #[test]
    fn gate_opening_is_free_and_the_frame_is_not() {
        let spec = GateSpec::default();
        let scene = Scene::gates(&Reference::Figure8, &[0.8], &spec).unwrap();
        let s = Reference::Figure8.sample(0.8);
        let c = s.position;
        assert!(scene.clearance(&c) > 0.0);
        // The gate faces x there (the figure-8 moves mostly along x at t = 0.8).
        assert!(s.velocity.x.abs() > s.velocity.y.abs());
        let post = c + Vector3::new(0.0, 0.5 * spec.width + 0.5 * spec.frame, 0.0);
        assert!(scene.clearance(&post) < 0.0);
        let lintel = c + Vector3::new(0.0, 0.0, 0.5 * spec.height + 0.5 * spec.frame);
        assert!(scene.clearance(&lintel) < 0.0);
    }

    #[test]
    fn bad_specs_are_named() {
        let e = Scene::forest(
            &line(),
            &ForestSpec {
                radius: [-0.1, 0.2],
                ..ForestSpec::default()
            },
            0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("radius"), "{e}");
        let e = Scene::gates(
            &line(),
            &[1.0],
            &GateSpec {
                width: f64::NAN,
                ..GateSpec::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("width"), "{e}");
        let e = Scene::pillars_on(&line(), &[f64::NAN], 0.2, None, 0.3).unwrap_err();
        assert!(e.to_string().contains("times"), "{e}");
    }
}
