//! WGS84 <-> a local east/north plane.
//!
//! The engine works in metres on a plane tangent to the WGS84 ellipsoid at a local
//! origin (the first beacon fixed, or a configured point). The conversion is the
//! ellipsoidal one (geodetic -> ECEF -> ENU rotation at the origin, via `map_3d`), not a
//! spherical approximation. Heights are ignored: the road is taken on the ellipsoid
//! (altitude 0), and east/north are those of that surface point in the origin's frame.

use map_3d::{Ellipsoid, enu2geodetic, geodetic2enu};

/// A local east/north/up frame anchored at a WGS84 point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    lat0_rad: f64,
    lon0_rad: f64,
}

/// [`LocalFrame::to_wgs84`]'s altitude is solved to this (m): an altitude error `h` at
/// `d` from the origin moves the point by `h d / R` across the ground, a hundredth of a
/// millimetre for a millimetre at 60 km.
const ALTITUDE_SOLVED_M: f64 = 1e-3;

impl LocalFrame {
    pub fn new(lat0_deg: f64, lon0_deg: f64) -> Self {
        Self {
            lat0_rad: lat0_deg.to_radians(),
            lon0_rad: lon0_deg.to_radians(),
        }
    }

    /// The origin (latitude, longitude) in degrees.
    pub fn origin_deg(&self) -> (f64, f64) {
        (self.lat0_rad.to_degrees(), self.lon0_rad.to_degrees())
    }

    /// WGS84 (degrees) -> (east, north) metres.
    pub fn to_local(&self, lat_deg: f64, lon_deg: f64) -> (f64, f64) {
        let (e, n, _u) = geodetic2enu(
            lat_deg.to_radians(),
            lon_deg.to_radians(),
            0.0,
            self.lat0_rad,
            self.lon0_rad,
            0.0,
            Ellipsoid::WGS84,
        );
        (e, n)
    }

    /// (east, north) metres -> WGS84 (latitude, longitude) degrees: the point on the
    /// ellipsoid whose local east/north are these (the tangent plane lies above the
    /// surface away from the origin, so the up coordinate is solved for altitude 0; two
    /// steps reach a tenth of a millimetre at 10 km, and the steps stop once the altitude is
    /// within [`ALTITUDE_SOLVED_M`]).
    pub fn to_wgs84(&self, east_m: f64, north_m: f64) -> (f64, f64) {
        let mut up = 0.0;
        let mut lat_lon = (0.0, 0.0);
        for _ in 0..3 {
            let (lat, lon, alt) = enu2geodetic(
                east_m,
                north_m,
                up,
                self.lat0_rad,
                self.lon0_rad,
                0.0,
                Ellipsoid::WGS84,
            );
            lat_lon = (lat.to_degrees(), lon.to_degrees());
            if alt.abs() < ALTITUDE_SOLVED_M {
                break;
            }
            up -= alt;
        }
        lat_lon
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origin_maps_to_zero() {
        let f = LocalFrame::new(34.7, 137.7);
        let (e, n) = f.to_local(34.7, 137.7);
        assert!(e.abs() < 1e-6 && n.abs() < 1e-6);
    }

    #[test]
    fn round_trip_within_a_millimetre_over_ten_kilometres() {
        let f = LocalFrame::new(34.7, 137.7);
        for &(e, n) in &[
            (0.0, 0.0),
            (1000.0, -250.0),
            (-7000.0, 7000.0),
            (10_000.0, 3.0),
        ] {
            let (lat, lon) = f.to_wgs84(e, n);
            let (e2, n2) = f.to_local(lat, lon);
            assert!(
                (e - e2).abs() < 1e-3 && (n - n2).abs() < 1e-3,
                "{e},{n} -> {e2},{n2}"
            );
        }
    }

    #[test]
    fn one_arc_second_of_latitude_is_about_thirty_metres_north() {
        // WGS84 meridian radius of curvature at 34.7 N is about 6,356 km * ... -> 30.8 m per arc second.
        let f = LocalFrame::new(34.7, 137.7);
        let (e, n) = f.to_local(34.7 + 1.0 / 3600.0, 137.7);
        assert!(e.abs() < 1e-3);
        assert!((n - 30.82).abs() < 0.05, "north {n}");
        // and a longitude arc second is shorter by cos(lat) (prime-vertical radius)
        let (e, _) = f.to_local(34.7, 137.7 + 1.0 / 3600.0);
        assert!((e - 25.42).abs() < 0.05, "east {e}");
    }
}
