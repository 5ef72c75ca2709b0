//! The scene frame: the one frame every position in ntm is expressed in.
//!
//! - Right-handed, `z` up; the ground is the plane `z = 0`.
//! - Positions are in **normalized units (nu)**. The built-in scenes span
//!   `x, y ∈ [-1, 1]`; an imported mesh is scaled uniformly so that its horizontal
//!   extent spans `[-0.9, 0.9]` and translated so that it stands on `z = 0`
//!   (see [`crate::scene::Normalization`]). Each scene records how many metres one
//!   normalized unit stands for (`metres_per_unit`), for people and for speed limits.
//! - Time is in seconds.
//! - The **flyable volume** ([`Bounds`]) is an axis-aligned box from the ground to the
//!   ceiling; leaving it counts as an environment collision.

use serde::{Deserialize, Serialize};

/// A position in the scene frame, in normalized units.
pub type Point = nalgebra::Point3<f32>;
/// A displacement in the scene frame, in normalized units.
pub type Vector = nalgebra::Vector3<f32>;

/// An axis-aligned box in the scene frame (normalized units): the flyable volume of a
/// scene, or the box an SDF grid covers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    /// Smallest corner (`z` = ground for a flyable volume).
    pub min: Point,
    /// Largest corner (`z` = ceiling for a flyable volume).
    pub max: Point,
}

impl Bounds {
    /// A box from two corners; `min` must be below `max` on every axis.
    pub fn new(min: Point, max: Point) -> Self {
        Self { min, max }
    }

    /// Whether `p` lies in the closed box.
    pub fn contains(&self, p: &Point) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// Edge lengths of the box (nu).
    pub fn size(&self) -> Vector {
        self.max - self.min
    }

    /// The box shrunk by `margin_nu` on every side (empty boxes keep `min <= max` false).
    pub fn shrunk(&self, margin_nu: f32) -> Self {
        let m = Vector::repeat(margin_nu);
        Self::new(self.min + m, self.max - m)
    }

    /// The box grown by `margin_nu` on every side.
    pub fn grown(&self, margin_nu: f32) -> Self {
        self.shrunk(-margin_nu)
    }

    /// Whether every axis has `min < max`.
    pub fn is_non_empty(&self) -> bool {
        (0..3).all(|i| self.min[i] < self.max[i])
    }

    /// The box as `[min_x, min_y, min_z, max_x, max_y, max_z]`, for reports and hashing.
    pub fn to_array(&self) -> [f32; 6] {
        [self.min.x, self.min.y, self.min.z, self.max.x, self.max.y, self.max.z]
    }
}
