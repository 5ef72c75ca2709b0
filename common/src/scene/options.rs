//! How a mesh file's frame and units map into the scene frame: which axis is up, and how
//! many metres one file unit is. Parsed from flags (`--up-axis`, `--units`) and from a
//! scene manifest (FORMATS.md, *Scene manifest*).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A flag or manifest value that names no axis or unit.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum OptionError {
    /// Not one of `x`, `y`, `z`, optionally signed.
    #[error("'{0}' is no up axis: use x, y or z, optionally signed (+y, -z)")]
    UpAxis(String),
    /// Not one of `m`, `cm`, `mm`, `nu` nor a positive number of metres.
    #[error("'{0}' is no unit: use m, cm, mm, nu, or the metres one file unit stands for (e.g. 0.3048)")]
    Units(String),
}

/// The file's axis that points up, and its sign: `+y` for most CAD and game exports
/// (OBJ, glTF), `+z` for GIS and ntm's own exports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct UpAxis {
    /// 0, 1, 2 for x, y, z.
    axis: u8,
    /// Whether the negative direction is up.
    negative: bool,
}

impl UpAxis {
    /// `+z`: the scene frame's own convention, and the default.
    pub const Z: Self = Self { axis: 2, negative: false };
    /// `+y`: most CAD and game exports.
    pub const Y: Self = Self { axis: 1, negative: false };

    /// `p` (file frame) rotated into a right-handed `z`-up frame: the file's up axis
    /// becomes `+z`. A rotation (determinant +1), so triangles keep their winding.
    pub fn to_z_up(self, p: [f32; 3]) -> [f32; 3] {
        let [x, y, z] = p;
        match (self.axis, self.negative) {
            (0, false) => [y, z, x],
            (0, true) => [z, y, -x],
            (1, false) => [x, -z, y],
            (1, true) => [x, z, -y],
            (_, false) => [x, y, z],
            (_, true) => [x, -y, -z],
        }
    }
}

impl Default for UpAxis {
    fn default() -> Self {
        Self::Z
    }
}

impl fmt::Display for UpAxis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}", if self.negative { "-" } else { "+" }, ["x", "y", "z"][usize::from(self.axis.min(2))])
    }
}

impl FromStr for UpAxis {
    type Err = OptionError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        let (negative, name) = match t.strip_prefix('-') {
            Some(rest) => (true, rest),
            None => (false, t.strip_prefix('+').unwrap_or(&t)),
        };
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return Err(OptionError::UpAxis(s.to_owned())),
        };
        Ok(Self { axis, negative })
    }
}

impl TryFrom<String> for UpAxis {
    type Error = OptionError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<UpAxis> for String {
    fn from(u: UpAxis) -> Self {
        u.to_string()
    }
}

/// The length one file unit stands for.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Units {
    /// A file unit is this many metres (`m` = 1, `cm` = 0.01, `mm` = 0.001, or any
    /// positive figure); the mesh is scaled into the scene frame (FORMATS.md).
    Metres(f64),
    /// The file is already in the scene frame (normalized units, `z` up, standing on
    /// the ground: an `ntm scene export`); it is taken as it is, one nu standing for
    /// one metre.
    Normalized,
}

impl Default for Units {
    fn default() -> Self {
        Self::Metres(1.0)
    }
}

impl fmt::Display for Units {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Normalized => f.write_str("nu"),
            Self::Metres(1.0) => f.write_str("m"),
            Self::Metres(0.01) => f.write_str("cm"),
            Self::Metres(0.001) => f.write_str("mm"),
            Self::Metres(m) => write!(f, "{m}"),
        }
    }
}

impl FromStr for Units {
    type Err = OptionError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || OptionError::Units(s.to_owned());
        Ok(match s.trim().to_ascii_lowercase().as_str() {
            "m" => Self::Metres(1.0),
            "cm" => Self::Metres(0.01),
            "mm" => Self::Metres(0.001),
            "nu" => Self::Normalized,
            other => {
                let m: f64 = other.parse().map_err(|_| bad())?;
                if !(m.is_finite() && m > 0.0) {
                    return Err(bad());
                }
                Self::Metres(m)
            }
        })
    }
}

impl TryFrom<String> for Units {
    type Error = OptionError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<Units> for String {
    fn from(u: Units) -> Self {
        u.to_string()
    }
}

/// How a mesh file is read into the scene frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImportOptions {
    /// The file's up axis.
    #[serde(default)]
    pub up_axis: UpAxis,
    /// The file's units.
    #[serde(default)]
    pub units: Units,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_up_axis_becomes_plus_z_by_a_rotation() {
        for name in ["x", "+x", "-x", "y", "-y", "z", "-z"] {
            let up: UpAxis = name.parse().expect("axis");
            let mut along = [0.0f32; 3];
            along[usize::from(up.axis)] = if up.negative { -1.0 } else { 1.0 };
            assert_eq!(up.to_z_up(along), [0.0, 0.0, 1.0], "{name}");
            // A rotation: the images of x and y, crossed, give the image of z.
            let (ex, ey, ez) = (up.to_z_up([1.0, 0.0, 0.0]), up.to_z_up([0.0, 1.0, 0.0]), up.to_z_up([0.0, 0.0, 1.0]));
            let c = [ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2], ex[0] * ey[1] - ex[1] * ey[0]];
            assert_eq!(c, ez, "{name} keeps handedness");
            assert_eq!(up.to_string().parse::<UpAxis>(), Ok(up));
        }
        assert!(matches!("w".parse::<UpAxis>(), Err(OptionError::UpAxis(_))));
    }

    #[test]
    fn units_parse_and_print_back() {
        assert_eq!("cm".parse::<Units>(), Ok(Units::Metres(0.01)));
        assert_eq!("0.3048".parse::<Units>(), Ok(Units::Metres(0.3048)));
        assert_eq!("NU".parse::<Units>(), Ok(Units::Normalized));
        for bad in ["", "-1", "0", "inf", "feet"] {
            assert!(bad.parse::<Units>().is_err(), "{bad}");
        }
        for u in [Units::Metres(1.0), Units::Metres(0.001), Units::Metres(2.5), Units::Normalized] {
            assert_eq!(u.to_string().parse::<Units>(), Ok(u));
        }
    }
}
