//! Physical parameters of the quadcopter (the seed's parameter table).

use serde::{Deserialize, Serialize};

use crate::error::{PlantError, Result};

/// Physical parameters of the quadcopter.
///
/// The defaults are the seed paper's parameter table. Every field can be overridden; call
/// [`QuadParams::validate`] (done by every constructor that takes parameters) before use.
///
/// ```
/// use quadnmpc_plant::QuadParams;
/// let p = QuadParams { mass: 1.5, ..QuadParams::default() };
/// assert!(p.validate().is_ok());
/// assert!((p.hover_input() - 1.5 * 9.81 / 4.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QuadParams {
    /// Mass `m` [kg]. Default 2.0.
    pub mass: f64,
    /// Gravitational acceleration `g` [m/s²], acting along −z (z up). Default 9.81.
    pub gravity: f64,
    /// Moment of inertia about the body x axis `Ix` [kg·m²]. Default 1.2.
    pub ixx: f64,
    /// Moment of inertia about the body y axis `Iy` [kg·m²]. Default 1.2.
    pub iyy: f64,
    /// Moment of inertia about the body z axis `Iz` [kg·m²]. Default 2.3.
    pub izz: f64,
    /// Distance from a rotor centre to the centre of mass `L` [m]. Default 0.25.
    pub arm_length: f64,
    /// Thrust coefficient `α` [N·s²]: rotor thrust = α·wᵢ². Default 1.0.
    pub thrust_coeff: f64,
    /// Drag (yaw-moment) coefficient `β` [N·m·s²]: yaw moment = β·(±wᵢ²). Default 0.2.
    pub drag_coeff: f64,
}

impl Default for QuadParams {
    fn default() -> Self {
        Self {
            mass: 2.0,
            gravity: 9.81,
            ixx: 1.2,
            iyy: 1.2,
            izz: 2.3,
            arm_length: 0.25,
            thrust_coeff: 1.0,
            drag_coeff: 0.2,
        }
    }
}

impl QuadParams {
    /// Field names in declaration order (used by the bindings for keyword overrides).
    pub const FIELDS: [&'static str; 8] = [
        "mass",
        "gravity",
        "ixx",
        "iyy",
        "izz",
        "arm_length",
        "thrust_coeff",
        "drag_coeff",
    ];

    /// Check every field: all finite; mass, inertias, arm length and thrust coefficient positive;
    /// gravity and drag coefficient non-negative.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("mass", self.mass),
            ("ixx", self.ixx),
            ("iyy", self.iyy),
            ("izz", self.izz),
            ("arm_length", self.arm_length),
            ("thrust_coeff", self.thrust_coeff),
        ];
        for (name, value) in positive {
            if !value.is_finite() || value <= 0.0 {
                return Err(PlantError::InvalidParameter {
                    name,
                    value,
                    reason: "must be finite and > 0",
                });
            }
        }
        for (name, value) in [("gravity", self.gravity), ("drag_coeff", self.drag_coeff)] {
            if !value.is_finite() || value < 0.0 {
                return Err(PlantError::InvalidParameter {
                    name,
                    value,
                    reason: "must be finite and >= 0",
                });
            }
        }
        Ok(())
    }

    /// Per-rotor input `U = w²` that holds the vehicle level in hover: `m·g / (4α)`.
    pub fn hover_input(&self) -> f64 {
        self.mass * self.gravity / (4.0 * self.thrust_coeff)
    }

    /// Get a field by name (see [`QuadParams::FIELDS`]).
    pub fn get(&self, name: &str) -> Option<f64> {
        Some(match name {
            "mass" => self.mass,
            "gravity" => self.gravity,
            "ixx" => self.ixx,
            "iyy" => self.iyy,
            "izz" => self.izz,
            "arm_length" => self.arm_length,
            "thrust_coeff" => self.thrust_coeff,
            "drag_coeff" => self.drag_coeff,
            _ => return None,
        })
    }

    /// Set a field by name; returns `false` if there is no such field. Does not validate.
    pub fn set(&mut self, name: &str, value: f64) -> bool {
        let slot = match name {
            "mass" => &mut self.mass,
            "gravity" => &mut self.gravity,
            "ixx" => &mut self.ixx,
            "iyy" => &mut self.iyy,
            "izz" => &mut self.izz,
            "arm_length" => &mut self.arm_length,
            "thrust_coeff" => &mut self.thrust_coeff,
            "drag_coeff" => &mut self.drag_coeff,
            _ => return false,
        };
        *slot = value;
        true
    }
}
