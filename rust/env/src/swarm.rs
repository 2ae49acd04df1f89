//! Several vehicles per world ([`SwarmConfig`]): how many, where each one flies, how close they
//! may come, what a vehicle's termination ends and what each one sees of its neighbours.
//!
//! A batch of `n` rows with `vehicles = M` holds `n / M` worlds of `M` consecutive rows (row
//! `w·M + m` is vehicle `m` of world `w`): every buffer, view and per-row call of
//! [`crate::BatchEnv`] is per vehicle, as a parameter-shared vector env wants it. A world is
//! reset and autoreset as a whole. With `M = 1` (the default) a batch is exactly the
//! single-vehicle environment, bit for bit.

use nalgebra::Vector3;
use quadnmpc_plant::{scene::DEFAULT_VEHICLE_RADIUS, Reference};
use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result};

/// Most vehicles per world.
pub const MAX_VEHICLES: usize = 64;
/// Entries per observed neighbour: its position and velocity relative to the vehicle
/// (`p_j − p_i`, `v_j − v_i`) and 1 (0 for an absent neighbour, whose row is all zeros).
pub const NEIGHBOUR_BLOCK: usize = 7;
/// Smallest centre distance [m] between two default formation places (a ring).
const RING_SPACING: f64 = 1.0;

/// What the termination of one vehicle (a collision, a tilt, ...) ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EndScope {
    /// The world's episode: the vehicle is terminated, every other vehicle of its world is
    /// truncated ([`crate::DoneReason::Partner`]) in the same step, and the world resets as a
    /// whole (gym-pybullet-drones' multi-agent aviaries).
    #[default]
    World,
    /// The vehicle's own: it leaves the world (held where it ended, no longer stepped, seen
    /// or collided with; later rows carry reward 0 and no flags) and the world goes on until
    /// no vehicle is left or the time limit (PettingZoo's agents that leave `env.agents`).
    Vehicle,
}

/// Where each vehicle of a world flies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Layout {
    /// Every vehicle flies the task's reference translated by its `offset` [m] and delayed by
    /// its `delay` [s] (added to the world's phase). Empty `offsets`: a horizontal ring around
    /// the reference, its neighbours 1 m apart (radius `max(0.5, 0.5 / sin(π/M))`; none for
    /// one vehicle); empty `delays`: none. Formation flight along the seed's figure-8 or
    /// spiral; with the hover task, a multi-hover.
    Formation {
        /// One translation per vehicle, or none.
        #[serde(default)]
        offsets: Vec<[f64; 3]>,
        /// One delay per vehicle, or none.
        #[serde(default)]
        delays: Vec<f64>,
    },
    /// The antipodal position swap: vehicle `m` starts at angle `2π m / M` on a horizontal
    /// circle of `radius` [m] at `height` [m] and flies a minimum-jerk straight line through
    /// the centre to the opposite point in `duration` [s], held there after. The lines all
    /// cross the centre at `duration / 2`: the references collide, the vehicles must not.
    /// The task's reference is not used.
    Swap {
        /// Circle radius [m]. Default 2.
        #[serde(default = "default_swap_radius")]
        radius: f64,
        /// Circle height [m]. Default 1.
        #[serde(default = "default_swap_height")]
        height: f64,
        /// Time of the crossing [s]. Default 8.
        #[serde(default = "default_swap_duration")]
        duration: f64,
    },
}

fn default_swap_radius() -> f64 {
    2.0
}
fn default_swap_height() -> f64 {
    1.0
}
fn default_swap_duration() -> f64 {
    8.0
}

impl Default for Layout {
    fn default() -> Self {
        Self::Formation {
            offsets: Vec::new(),
            delays: Vec::new(),
        }
    }
}

impl Layout {
    /// The antipodal swap with its defaults (radius 2 m, height 1 m, 8 s).
    pub fn swap() -> Self {
        Self::Swap {
            radius: default_swap_radius(),
            height: default_swap_height(),
            duration: default_swap_duration(),
        }
    }
}

/// Several vehicles per world. Default: one (the single-vehicle environment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SwarmConfig {
    /// Vehicles per world `M` (`1..=`[`MAX_VEHICLES`]); the batch's row count must be a
    /// multiple of it. Default 1.
    pub vehicles: usize,
    /// Where each vehicle flies. Default [`Layout::Formation`] with its default ring.
    pub layout: Layout,
    /// Each vehicle is a sphere of this radius [m] for vehicle–vehicle contact: two vehicles
    /// collide when their centres are closer than twice it. Default the obstacles' vehicle
    /// radius, 0.3 (the seed's arm length plus a rotor).
    pub radius: f64,
    /// A vehicle–vehicle contact terminates the vehicles in it
    /// ([`crate::DoneReason::Collision`]); otherwise it only counts in the safety cost.
    /// Default true.
    pub terminate_on_collision: bool,
    /// What one vehicle's termination ends. Default [`EndScope::World`].
    pub end: EndScope,
    /// Number `K` of nearest other vehicles of the world in each observation
    /// ([`NEIGHBOUR_BLOCK`] entries each, nearest first, after the obstacle entries and before
    /// the history); at most `M − 1`. Default 0.
    pub neighbours: usize,
    /// A sensing range [m]: only other vehicles whose centres are at most this far are
    /// observed as neighbours; farther ones are absent (all zeros), as a departed one is.
    /// Contact and clearance still see every vehicle. Default `None`: no range.
    pub neighbour_range: Option<f64>,
}

impl Default for SwarmConfig {
    fn default() -> Self {
        Self {
            vehicles: 1,
            layout: Layout::default(),
            radius: DEFAULT_VEHICLE_RADIUS,
            terminate_on_collision: true,
            end: EndScope::World,
            neighbours: 0,
            neighbour_range: None,
        }
    }
}

fn bad(name: &'static str, value: impl std::fmt::Debug, reason: &'static str) -> EnvError {
    EnvError::InvalidConfig {
        name,
        value: format!("{value:?}"),
        reason,
    }
}

impl SwarmConfig {
    /// Observation entries of the neighbours (`7·K`).
    pub fn obs_dim(&self) -> usize {
        NEIGHBOUR_BLOCK * self.neighbours
    }

    /// True for more than one vehicle per world.
    pub fn is_multi(&self) -> bool {
        self.vehicles > 1
    }

    /// Check the settings; `drawn_references`: the task draws a reference per episode (a
    /// track task), which several vehicles cannot share as a layout.
    pub fn validate(&self, drawn_references: bool) -> Result<()> {
        let m = self.vehicles;
        if !(1..=MAX_VEHICLES).contains(&m) {
            return Err(bad("swarm.vehicles", m, "must be in 1..=64"));
        }
        if self.neighbours >= m.max(1) && self.neighbours > 0 {
            return Err(bad(
                "swarm.neighbours",
                self.neighbours,
                "must be at most vehicles - 1",
            ));
        }
        if let Some(r) = self.neighbour_range {
            if !(r.is_finite() && r > 0.0) {
                return Err(bad("swarm.neighbour_range", r, "must be finite and > 0 m"));
            }
        }
        if !(self.radius.is_finite() && self.radius >= 0.0 && self.radius <= 100.0) {
            return Err(bad("swarm.radius", self.radius, "must be in [0, 100] m"));
        }
        if m > 1 && drawn_references {
            return Err(bad(
                "swarm.vehicles",
                m,
                "a track task draws one reference per vehicle; several vehicles fly a fixed task",
            ));
        }
        match &self.layout {
            Layout::Formation { offsets, delays } => {
                if !(offsets.is_empty() || offsets.len() == m) {
                    return Err(bad(
                        "swarm.layout.offsets",
                        offsets.len(),
                        "must be empty or one offset per vehicle",
                    ));
                }
                if offsets.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(bad("swarm.layout.offsets", offsets, "must be finite"));
                }
                if !(delays.is_empty() || delays.len() == m) {
                    return Err(bad(
                        "swarm.layout.delays",
                        delays.len(),
                        "must be empty or one delay per vehicle",
                    ));
                }
                if delays.iter().any(|v| !(v.is_finite() && v.abs() <= 1e6)) {
                    return Err(bad(
                        "swarm.layout.delays",
                        delays,
                        "must be finite, |delay| <= 1e6 s",
                    ));
                }
            }
            Layout::Swap {
                radius,
                height,
                duration,
            } => {
                if m < 2 {
                    return Err(bad("swarm.vehicles", m, "a swap needs at least 2 vehicles"));
                }
                if !(radius.is_finite() && *radius > 0.0 && *radius <= 1e3) {
                    return Err(bad("swarm.layout.radius", radius, "must be in (0, 1000] m"));
                }
                if !(height.is_finite() && height.abs() <= 1e3) {
                    return Err(bad("swarm.layout.height", height, "must be finite"));
                }
                if !(duration.is_finite() && *duration >= 0.5 && *duration <= 3600.0) {
                    return Err(bad(
                        "swarm.layout.duration",
                        duration,
                        "must be in [0.5, 3600] s",
                    ));
                }
            }
        }
        Ok(())
    }

    /// The reference time delay [s] of vehicle `m` (0 but for a formation's delays).
    pub fn delay(&self, m: usize) -> f64 {
        match &self.layout {
            Layout::Formation { delays, .. } => delays.get(m).copied().unwrap_or(0.0),
            Layout::Swap { .. } => 0.0,
        }
    }

    /// The reference of each vehicle (`vehicles` of them) given the task's.
    ///
    /// ```
    /// use quadnmpc_env::swarm::{Layout, SwarmConfig};
    /// use quadnmpc_plant::Reference;
    /// let cfg = SwarmConfig { vehicles: 4, layout: Layout::swap(), ..Default::default() };
    /// let refs = cfg.references(&Reference::Figure8).unwrap();
    /// // Vehicle 0 starts at (2, 0, 1) and ends at (−2, 0, 1).
    /// approx::assert_abs_diff_eq!(refs[0].sample(0.0).position.x, 2.0, epsilon = 1e-12);
    /// approx::assert_abs_diff_eq!(refs[0].sample(8.0).position.x, -2.0, epsilon = 1e-12);
    /// ```
    pub fn references(&self, task: &Reference) -> Result<Vec<Reference>> {
        let m = self.vehicles;
        match &self.layout {
            Layout::Formation { offsets, .. } => Ok((0..m)
                .map(|k| {
                    let off = offsets
                        .get(k)
                        .map(|o| Vector3::from(*o))
                        .unwrap_or_else(|| ring_place(k, m));
                    task.clone().offset(off)
                })
                .collect()),
            Layout::Swap {
                radius,
                height,
                duration,
            } => (0..m)
                .map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / m as f64;
                    let start = Vector3::new(radius * a.cos(), radius * a.sin(), *height);
                    let goal = Vector3::new(-start.x, -start.y, *height);
                    min_jerk_line(start, goal, *duration)
                })
                .collect::<std::result::Result<_, _>>()
                .map_err(EnvError::from),
        }
    }
}

/// Vehicle `k`'s place of `m` on the default ring (none for one vehicle).
fn ring_place(k: usize, m: usize) -> Vector3<f64> {
    if m <= 1 {
        return Vector3::zeros();
    }
    let rho = (0.5 * RING_SPACING / (std::f64::consts::PI / m as f64).sin()).max(0.5);
    let a = std::f64::consts::TAU * k as f64 / m as f64;
    Vector3::new(rho * a.cos(), rho * a.sin(), 0.0)
}

/// A minimum-jerk straight line from `start` to `goal` in `duration` [s] (zero velocity and
/// acceleration at both ends), held at both ends outside: a spline through samples every
/// 0.05 s, from 1 s before to 1 s after.
fn min_jerk_line(
    start: Vector3<f64>,
    goal: Vector3<f64>,
    duration: f64,
) -> quadnmpc_plant::Result<Reference> {
    let n = (duration / 0.05).ceil() as i64;
    let lead = 20;
    let times: Vec<f64> = (-lead..=n + lead)
        .map(|k| duration * k as f64 / n as f64)
        .collect();
    let positions = times
        .iter()
        .map(|&t| {
            let s = (t / duration).clamp(0.0, 1.0);
            let h = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
            start + (goal - start) * h
        })
        .collect();
    Reference::from_samples(times, positions, None)
}
