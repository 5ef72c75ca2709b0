//! The site frame: where a scene stands in the world, for people and for clients that
//! speak metres (WIRE.md, *Frames and units*).
//!
//! - The **site frame** is a local east-north-up frame (ENU, REP-103): right-handed,
//!   `x` east, `y` north, `z` up, in **metres**. Its origin is the origin of the mesh
//!   file the scene came from (after turning the file's up axis to `z`), so that a site
//!   surveyed in a local frame keeps its own coordinates; for a built-in scene (and a file
//!   read as `--units nu`) it is the scene frame's origin, the centre of the ground.
//!   The site frame and the scene frame share their axes: a position in metres is the
//!   scene-frame position minus the origin, times the scene's metres per nu.
//! - The site frame may be **anchored** on the WGS84 ellipsoid: [`GeoOrigin`] gives the
//!   latitude, longitude and ellipsoidal height of its origin, and [`SiteFrame`] converts
//!   between site metres and WGS84 through Earth-centred coordinates (ECEF), exactly (no
//!   flat-Earth approximation; the `map_3d` crate's formulas, as pymap3d's).
//!
//! The scene frame in normalized units stays what the planner and the network see;
//! [`SiteFrame`] is the one place where the two meet.

use serde::{Deserialize, Serialize};

/// A WGS84 position: geodetic latitude and longitude (degrees, north and east positive)
/// and height above the ellipsoid (metres; not above mean sea level).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wgs84 {
    /// Geodetic latitude (degrees), in [-90, 90].
    pub latitude_deg: f64,
    /// Longitude (degrees), in [-180, 180].
    pub longitude_deg: f64,
    /// Height above the WGS84 ellipsoid (m).
    pub altitude_m: f64,
}

/// The WGS84 position of a site frame's origin (see the module doc).
pub type GeoOrigin = Wgs84;

/// Highest and lowest ellipsoidal height accepted for a position (m): from below the Dead
/// Sea's shore to far above any drone.
pub const ALTITUDE_RANGE_M: (f64, f64) = (-11_000.0, 100_000.0);

/// A WGS84 position or geo origin that cannot be used.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum SiteError {
    /// Latitude, longitude or height out of range, or not a number.
    #[error(
        "{what} is no WGS84 position: latitude {lat} (degrees, in [-90, 90]), longitude {lon} (degrees, in [-180, 180]), altitude {alt} (m above the ellipsoid, in [-11000, 100000])"
    )]
    OutOfRange {
        /// What was given (a flag, a key).
        what: String,
        /// Latitude given (degrees).
        lat: f64,
        /// Longitude given (degrees).
        lon: f64,
        /// Altitude given (m).
        alt: f64,
    },
    /// Text that is not `LAT,LON,ALT`.
    #[error("'{0}' is no geo origin: give LAT,LON,ALT (degrees, degrees, metres above the WGS84 ellipsoid)")]
    Syntax(String),
    /// A WGS84 position for a site frame that has no geo origin.
    #[error("the site frame has no geo origin (set one with --geo-origin or the scene manifest's geo_origin)")]
    NoGeoOrigin,
}

impl Wgs84 {
    /// A checked position: every number finite and in range (see [`SiteError::OutOfRange`]).
    pub fn new(latitude_deg: f64, longitude_deg: f64, altitude_m: f64, what: &str) -> Result<Self, SiteError> {
        let ok = (-90.0..=90.0).contains(&latitude_deg)
            && (-180.0..=180.0).contains(&longitude_deg)
            && (ALTITUDE_RANGE_M.0..=ALTITUDE_RANGE_M.1).contains(&altitude_m);
        if ok {
            Ok(Self { latitude_deg, longitude_deg, altitude_m })
        } else {
            Err(SiteError::OutOfRange { what: what.to_owned(), lat: latitude_deg, lon: longitude_deg, alt: altitude_m })
        }
    }

    /// `[latitude_deg, longitude_deg, altitude_m]`, the order of the wire's `_wgs84` keys.
    pub fn to_array(self) -> [f64; 3] {
        [self.latitude_deg, self.longitude_deg, self.altitude_m]
    }
}

impl std::str::FromStr for Wgs84 {
    type Err = SiteError;
    /// `LAT,LON,ALT` (degrees, degrees, metres), as `--geo-origin` takes it.
    fn from_str(s: &str) -> Result<Self, SiteError> {
        let syntax = || SiteError::Syntax(s.to_owned());
        let parts: Vec<f64> =
            s.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|_| syntax())?;
        let [lat, lon, alt] = parts[..] else { return Err(syntax()) };
        Self::new(lat, lon, alt, "--geo-origin")
    }
}

/// How the scene frame (nu) maps into the site frame (metres, ENU) and, when anchored,
/// onto WGS84 (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SiteFrame {
    /// Metres one normalized unit stands for (the scene's `metres_per_unit`).
    pub metres_per_unit: f64,
    /// The site frame's origin, in the scene frame (nu).
    pub origin_nu: [f64; 3],
    /// Where the origin lies on Earth, if the site is anchored.
    pub geo_origin: Option<GeoOrigin>,
}

impl SiteFrame {
    /// A scene-frame position (nu) in the site frame (m, ENU).
    pub fn site_m_from_nu(&self, p_nu: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| (p_nu[i] - self.origin_nu[i]) * self.metres_per_unit)
    }

    /// A site-frame position (m, ENU) in the scene frame (nu).
    pub fn nu_from_site_m(&self, p_m: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| p_m[i] / self.metres_per_unit + self.origin_nu[i])
    }

    /// A velocity or displacement in the scene frame (nu, nu/s) in the site frame (m, m/s):
    /// the axes are shared, only the scale differs.
    pub fn site_m_from_nu_vector(&self, v_nu: [f64; 3]) -> [f64; 3] {
        v_nu.map(|c| c * self.metres_per_unit)
    }

    /// A site-frame displacement or velocity (m, m/s) in the scene frame (nu, nu/s).
    pub fn nu_from_site_m_vector(&self, v_m: [f64; 3]) -> [f64; 3] {
        v_m.map(|c| c / self.metres_per_unit)
    }

    /// A site-frame position (m, ENU) on WGS84; needs a geo origin.
    pub fn wgs84_from_site_m(&self, p_m: [f64; 3]) -> Result<Wgs84, SiteError> {
        let o = self.geo_origin.ok_or(SiteError::NoGeoOrigin)?;
        let (lat, lon, alt) = map_3d::enu2geodetic(
            p_m[0],
            p_m[1],
            p_m[2],
            o.latitude_deg.to_radians(),
            o.longitude_deg.to_radians(),
            o.altitude_m,
            map_3d::Ellipsoid::WGS84,
        );
        Ok(Wgs84 { latitude_deg: lat.to_degrees(), longitude_deg: lon.to_degrees(), altitude_m: alt })
    }

    /// A WGS84 position in the site frame (m, ENU); needs a geo origin.
    pub fn site_m_from_wgs84(&self, p: Wgs84) -> Result<[f64; 3], SiteError> {
        let o = self.geo_origin.ok_or(SiteError::NoGeoOrigin)?;
        let (e, n, u) = map_3d::geodetic2enu(
            p.latitude_deg.to_radians(),
            p.longitude_deg.to_radians(),
            p.altitude_m,
            o.latitude_deg.to_radians(),
            o.longitude_deg.to_radians(),
            o.altitude_m,
            map_3d::Ellipsoid::WGS84,
        );
        Ok([e, n, u])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn anchored(origin: Wgs84) -> SiteFrame {
        SiteFrame { metres_per_unit: 100.0, origin_nu: [0.0; 3], geo_origin: Some(origin) }
    }

    /// MathWorks' `geodetic2enu` example: the Matterhorn seen from Zermatt (WGS84),
    /// east -7134.8 m, north -4556.3 m, up 2852.4 m (their printed figures).
    #[test]
    fn matterhorn_from_zermatt() {
        let zermatt = Wgs84::new(46.017, 7.750, 1673.0, "test").expect("origin");
        let matterhorn = Wgs84::new(45.976, 7.658, 4531.0, "test").expect("point");
        let enu = anchored(zermatt).site_m_from_wgs84(matterhorn).expect("anchored");
        for (got, want) in enu.iter().zip([-7134.8, -4556.3, 2852.4]) {
            assert!((got - want).abs() < 0.05, "{enu:?}");
        }
    }

    /// Straight up from the origin is up; a point one degree of longitude east on the
    /// equator is `a sin(1 deg)` east and `a cos(1 deg) - a` up (`a`, the semi-major axis:
    /// the chord seen from the origin).
    #[test]
    fn known_answers_on_the_equator() {
        let f = anchored(Wgs84::new(0.0, 0.0, 0.0, "test").expect("origin"));
        let up = f.site_m_from_wgs84(Wgs84::new(0.0, 0.0, 250.0, "t").expect("p")).expect("anchored");
        assert!((up[0]).abs() < 1e-6 && (up[1]).abs() < 1e-6 && (up[2] - 250.0).abs() < 1e-6, "{up:?}");
        let east = f.site_m_from_wgs84(Wgs84::new(0.0, 1.0, 0.0, "t").expect("p")).expect("anchored");
        let a = 6_378_137.0_f64;
        assert!((east[0] - a * 1f64.to_radians().sin()).abs() < 1e-6, "{east:?}");
        assert!((east[2] - (a * 1f64.to_radians().cos() - a)).abs() < 1e-6, "{east:?}");
    }

    #[test]
    fn wgs84_round_trips_within_a_micrometre() {
        let f = anchored(Wgs84::new(-33.8568, 151.2153, 12.0, "test").expect("Sydney"));
        for p in [[0.0, 0.0, 0.0], [1250.0, -830.5, 95.25], [-20_000.0, 15_000.0, 400.0]] {
            let geo = f.wgs84_from_site_m(p).expect("anchored");
            let back = f.site_m_from_wgs84(geo).expect("anchored");
            for i in 0..3 {
                assert!((back[i] - p[i]).abs() < 1e-6, "{p:?} -> {geo:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn metres_and_nu_invert_each_other() {
        let f = SiteFrame { metres_per_unit: 57.6, origin_nu: [0.1, -0.2, 0.0], geo_origin: None };
        let p_m = f.site_m_from_nu([0.6, 0.3, 0.5]);
        assert!((p_m[0] - 28.8).abs() < 1e-9 && (p_m[1] - 28.8).abs() < 1e-9 && (p_m[2] - 28.8).abs() < 1e-9);
        let back = f.nu_from_site_m(p_m);
        assert!((back[0] - 0.6).abs() < 1e-12 && (back[1] - 0.3).abs() < 1e-12);
        assert_eq!(
            f.site_m_from_wgs84(Wgs84 { latitude_deg: 0.0, longitude_deg: 0.0, altitude_m: 0.0 }),
            Err(SiteError::NoGeoOrigin)
        );
    }

    #[test]
    fn geo_origins_parse_and_refuse() {
        let o: Wgs84 = "47.3977, 8.5456, 488".parse().expect("parses");
        assert_eq!(o.to_array(), [47.3977, 8.5456, 488.0]);
        assert!(matches!("47.3,8.5".parse::<Wgs84>(), Err(SiteError::Syntax(_))));
        assert!(matches!("91,0,0".parse::<Wgs84>(), Err(SiteError::OutOfRange { .. })));
        assert!(matches!("0,0,NaN".parse::<Wgs84>(), Err(SiteError::OutOfRange { .. })));
    }
}
