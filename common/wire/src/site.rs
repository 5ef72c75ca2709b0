//! Positions in the site frame on the wire: every position key of a message (`start`,
//! `trajectory`, ...) in normalized units has two optional twins, `<key>_m` (site frame:
//! metres, x east, y north, z up) and, for points, `<key>_wgs84` (`[latitude_deg,
//! longitude_deg, altitude_m]`); a velocity in nu/s has its twin in m/s. See WIRE.md,
//! *Frames and units*, and [`ntm_common::site`].
//!
//! A receiver turns the twins into the normalized key before the message is parsed
//! ([`to_scene_frame`]), so that everything past [`crate::decode`] sees the scene frame
//! only; a sender adds them ([`to_site_frame`]). A message may carry several forms of a
//! key (ntm's plans carry both), but they must name the same place (within
//! [`AGREEMENT_M`]), or it is refused as inconsistent.

use ciborium::Value;
use ntm_common::Bounds;
use ntm_common::site::{SiteError, SiteFrame, Wgs84};

use crate::WireError;

/// How far apart (m) two forms of one position may be and still agree: a millimetre,
/// plus a millionth of the distance from the origin (a float32 in metres at 20 km).
pub const AGREEMENT_M: f64 = 1e-3;

/// What a position key holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    /// `[x, y, z]`.
    Point,
    /// `[[x, y, z], ...]`.
    Points,
    /// `[[t_s, x, y, z], ...]`.
    Rows,
    /// `[[[t_s, x, y, z], ...], ...]`.
    RowsList,
    /// `[vx, vy, vz]`: a velocity, scaled but not moved.
    Velocity,
}

/// One position key of a message and its twins.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SiteKey {
    /// The key in normalized units (the message's field).
    pub nu: &'static str,
    /// Its twin in the site frame (metres, or m/s).
    pub metres: &'static str,
    /// Its WGS84 twin, for points.
    pub wgs84: Option<&'static str>,
    /// What it holds.
    pub shape: Shape,
}

impl SiteKey {
    /// A point key `k` with its twins `k_m` and `k_wgs84`.
    pub const fn point(nu: &'static str, metres: &'static str, wgs84: &'static str) -> Self {
        Self { nu, metres, wgs84: Some(wgs84), shape: Shape::Point }
    }
}

/// In which frame a message gave its positions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PositionFrame {
    /// Normalized units only (every client of the first wire).
    #[default]
    SceneNu,
    /// At least one position in metres or WGS84: answer it in metres.
    SiteMetres,
}

/// How a sender writes positions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Written {
    /// Normalized units only.
    Nu,
    /// Both normalized units and site metres (ntm's plans: any client reads them).
    NuAndMetres,
    /// Site metres only (a reply to a request in metres).
    Metres,
}

/// One coordinate triple of a key's value, with where it sits (row time first for rows).
type Triples = Vec<(Option<f64>, [f64; 3])>;

fn number(v: &Value) -> Option<f64> {
    match v {
        Value::Float(f) => Some(*f),
        Value::Integer(i) => Some(i128::from(*i) as f64),
        _ => None,
    }
}

fn numbers<const N: usize>(v: &Value) -> Option<[f64; N]> {
    let a = v.as_array()?;
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = number(x)?;
    }
    Some(out)
}

/// The value of `key` as coordinate triples (with row times), flattened in order, and
/// how many items each outer element has (for rebuilding nested shapes); `None` when the
/// shape is wrong.
fn triples(shape: Shape, v: &Value) -> Option<(Triples, Vec<usize>)> {
    let point = |v: &Value| numbers::<3>(v).map(|p| (None, p));
    let row = |v: &Value| numbers::<4>(v).map(|r| (Some(r[0]), [r[1], r[2], r[3]]));
    match shape {
        Shape::Point | Shape::Velocity => Some((vec![point(v)?], vec![])),
        Shape::Points => Some((v.as_array()?.iter().map(point).collect::<Option<_>>()?, vec![])),
        Shape::Rows => Some((v.as_array()?.iter().map(row).collect::<Option<_>>()?, vec![])),
        Shape::RowsList => {
            let mut all = Vec::new();
            let mut lens = Vec::new();
            for rows in v.as_array()? {
                let rows = rows.as_array()?;
                lens.push(rows.len());
                for r in rows {
                    all.push(row(r)?);
                }
            }
            Some((all, lens))
        }
    }
}

/// Rebuilds a value of `shape` from triples (rows keep their times); with `float32`, each
/// number as the float32 it rounds to (what ntm sends: its positions are float32, and
/// CBOR then takes 5 bytes a number).
fn build(shape: Shape, items: &[(Option<f64>, [f64; 3])], lens: &[usize], float32: bool) -> Value {
    let f = |x: f64| Value::Float(if float32 { f64::from(x as f32) } else { x });
    let item = |(t, p): &(Option<f64>, [f64; 3])| Value::Array(t.iter().chain(p).map(|&x| f(x)).collect());
    match shape {
        Shape::Point | Shape::Velocity => items.first().map_or(Value::Null, item),
        Shape::Points | Shape::Rows => Value::Array(items.iter().map(item).collect()),
        Shape::RowsList => {
            let mut rest = items;
            Value::Array(
                lens.iter()
                    .map(|&n| {
                        let (these, tail) = rest.split_at(n.min(rest.len()));
                        rest = tail;
                        Value::Array(these.iter().map(item).collect())
                    })
                    .collect(),
            )
        }
    }
}

fn position(entries: &[(Value, Value)], key: &str) -> Option<usize> {
    entries.iter().position(|(k, v)| k.as_text() == Some(key) && !v.is_null())
}

/// The site-frame metres of one form's triples (from nu, metres or WGS84).
fn in_metres(form: Form, frame: &SiteFrame, shape: Shape, field: &str, items: &mut Triples) -> Result<(), WireError> {
    for (t, p) in items.iter_mut() {
        if !(p.iter().chain(t.iter()).all(|c| c.is_finite())) {
            return Err(WireError::NonFinite { field: field.to_owned() });
        }
        *p = match (form, shape) {
            (Form::Nu, Shape::Velocity) => frame.site_m_from_nu_vector(*p),
            (Form::Nu, _) => frame.site_m_from_nu(*p),
            (Form::Metres, _) => *p,
            (Form::Wgs84, _) => {
                let geo = Wgs84::new(p[0], p[1], p[2], field)
                    .map_err(|e| WireError::OutOfBounds { field: field.to_owned(), detail: e.to_string() })?;
                frame.site_m_from_wgs84(geo).map_err(|e| match e {
                    SiteError::NoGeoOrigin => WireError::NoGeoOrigin { field: field.to_owned() },
                    other => WireError::OutOfBounds { field: field.to_owned(), detail: other.to_string() },
                })?
            }
        };
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Form {
    Nu,
    Metres,
    Wgs84,
}

/// Whether two forms of a key name the same places at the same times.
fn agree(a: &Triples, b: &Triples) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|((ta, pa), (tb, pb))| {
            let times = match (ta, tb) {
                (Some(x), Some(y)) => (x - y).abs() <= 1e-6 * (1.0 + x.abs()),
                (None, None) => true,
                _ => false,
            };
            let scale = pa.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
            times && pa.iter().zip(pb).all(|(x, y)| (x - y).abs() <= AGREEMENT_M + 1e-6 * scale)
        })
}

/// Turns every site-frame twin of `keys` in a message map into its normalized key
/// (replacing nothing that is there: several forms must agree) and drops the twins.
/// Returns whether any position came in metres or WGS84.
pub fn to_scene_frame(
    entries: &mut Vec<(Value, Value)>,
    keys: &[SiteKey],
    frame: &SiteFrame,
    bounds: &Bounds,
    message: &'static str,
) -> Result<PositionFrame, WireError> {
    let mut used = PositionFrame::SceneNu;
    for key in keys {
        // Most messages give nu alone: nothing to convert or compare.
        let twins = [Some(key.metres), key.wgs84];
        if !twins.iter().flatten().any(|name| entries.iter().any(|(k, _)| k.as_text() == Some(name))) {
            continue;
        }
        let forms = forms_in_metres(entries, key, frame, message)?;
        let Some(first) = forms.first() else { continue };
        if let Some(other) = forms[1..].iter().find(|f| !agree(&first.items, &f.items)) {
            let detail = format!("{} and {} name different places", first.name, other.name);
            return Err(WireError::Inconsistent { message, detail });
        }
        if forms.iter().any(|f| f.form != Form::Nu) {
            used = PositionFrame::SiteMetres;
        }
        if !forms.iter().any(|f| f.form == Form::Nu) {
            let value = nu_value(key, first, frame, bounds)?;
            entries.push((Value::Text(key.nu.to_owned()), value));
        }
        entries.retain(|(k, _)| k.as_text().is_none_or(|k| k != key.metres && Some(k) != key.wgs84));
    }
    Ok(used)
}

/// One form of a key that a message gave, in site metres.
struct FormInMetres {
    form: Form,
    /// The key it came on.
    name: &'static str,
    items: Triples,
    /// Items per outer element (nested shapes).
    lens: Vec<usize>,
}

/// Every form of `key` the message gives, each turned into site metres (the nu form in
/// a shape its parser refuses is left to the parser, which names what is wrong).
fn forms_in_metres(
    entries: &[(Value, Value)],
    key: &SiteKey,
    frame: &SiteFrame,
    message: &'static str,
) -> Result<Vec<FormInMetres>, WireError> {
    let mut forms = Vec::new();
    for (form, name) in [(Form::Nu, Some(key.nu)), (Form::Metres, Some(key.metres)), (Form::Wgs84, key.wgs84)] {
        let Some(name) = name else { continue };
        let Some(at) = position(entries, name) else { continue };
        let Some((mut items, lens)) = triples(key.shape, &entries[at].1) else {
            if form == Form::Nu {
                continue;
            }
            let detail = format!("{name}: not the shape of {}", key.nu);
            return Err(WireError::Malformed { message, detail });
        };
        in_metres(form, frame, key.shape, name, &mut items)?;
        forms.push(FormInMetres { form, name, items, lens });
    }
    Ok(forms)
}

/// The normalized value of `key` from a form in site metres; a position outside the
/// flyable volume is refused, named by the key it came on and told in metres.
fn nu_value(key: &SiteKey, given: &FormInMetres, frame: &SiteFrame, bounds: &Bounds) -> Result<Value, WireError> {
    let items: Triples = given
        .items
        .iter()
        .map(|(t, p)| {
            let nu = match key.shape {
                Shape::Velocity => frame.nu_from_site_m_vector(*p),
                _ => frame.nu_from_site_m(*p),
            };
            (*t, nu)
        })
        .collect();
    if key.shape != Shape::Velocity
        && let Some((_, p)) = items.iter().find(|(_, p)| !bounds.contains(&crate::to_point(p)))
    {
        let [lo, hi] = [bounds.min, bounds.max].map(|c| frame.site_m_from_nu([c.x, c.y, c.z].map(f64::from)));
        let back = frame.site_m_from_nu(*p).map(|c| (c * 1000.0).round() / 1000.0);
        let detail = format!("{back:?} m is outside the flyable volume {lo:.2?} to {hi:.2?} m (site frame)");
        return Err(WireError::OutOfBounds { field: given.name.to_owned(), detail });
    }
    Ok(build(key.shape, &items, &given.lens, false))
}

/// Adds the site-frame twin (metres) after every normalized key of `keys` that a message
/// map holds, and with [`Written::Metres`] drops the normalized key.
pub fn to_site_frame(entries: &mut Vec<(Value, Value)>, keys: &[SiteKey], frame: &SiteFrame, written: Written) {
    if written == Written::Nu {
        return;
    }
    for key in keys {
        let Some(at) = position(entries, key.nu) else { continue };
        let Some((mut items, lens)) = triples(key.shape, &entries[at].1) else { continue };
        if in_metres(Form::Nu, frame, key.shape, key.nu, &mut items).is_err() {
            continue; // a sender's own non-finite numbers: left for the receiver to refuse
        }
        let twin = (Value::Text(key.metres.to_owned()), build(key.shape, &items, &lens, true));
        if written == Written::Metres {
            entries[at] = twin;
        } else {
            entries.insert(at + 1, twin);
        }
    }
}
