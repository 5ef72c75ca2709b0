//! Number parsing that accepts what generic CBOR encoders write: any float width, and
//! integers where a float is expected (a Python client's `[0, 0, 0.5]`).

use serde::de::{self, Deserializer, Visitor};
use serde::{Deserialize, Serialize};

/// An `f64` that also deserializes from a CBOR integer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[serde(transparent)]
pub struct Num(pub f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Num;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Num, E> {
                Ok(Num(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_i128<E: de::Error>(self, v: i128) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_u128<E: de::Error>(self, v: u128) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
        }
        d.deserialize_any(V)
    }
}

/// `deserialize_with` for an `f64` field.
pub fn number<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Num::deserialize(d).map(|n| n.0)
}

/// `deserialize_with` for an `[f64; 3]` field.
pub fn point<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    <[Num; 3]>::deserialize(d).map(|a| a.map(|n| n.0))
}

/// `deserialize_with` for a `Vec<[f64; 3]>` field.
pub fn points<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 3]>, D::Error> {
    Vec::<[Num; 3]>::deserialize(d).map(|v| v.into_iter().map(|a| a.map(|n| n.0)).collect())
}

/// `deserialize_with` for a `Vec<[f64; 4]>` field (trajectory rows).
pub fn rows<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 4]>, D::Error> {
    Vec::<[Num; 4]>::deserialize(d).map(|v| v.into_iter().map(|a| a.map(|n| n.0)).collect())
}

/// `deserialize_with` for a `Vec<Vec<[f64; 4]>>` field (one trajectory per agent).
pub fn fleet_rows<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<[f64; 4]>>, D::Error> {
    Vec::<Vec<[Num; 4]>>::deserialize(d)
        .map(|v| v.into_iter().map(|t| t.into_iter().map(|a| a.map(|n| n.0)).collect()).collect())
}
