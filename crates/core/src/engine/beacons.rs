//! What the engine knows about roadside units: positions learnt from BEACON_INFO pages
//! (or the configured table); and the plane geometry of chords (signed rotation).

use crate::config::BeaconEntry;

/// The pages of one unit as last received: (time us, value deg).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pages {
    beacon_id: u16,
    latitude: Option<(i64, f64)>,
    longitude: Option<(i64, f64)>,
    updated_us: i64,
}

/// BEACON_INFO pages of the units in (or recently in) communication range.
/// Bounded: the pages of the `CAPACITY` most recently heard units are kept.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PageStore {
    pages: Vec<Pages>,
}

impl PageStore {
    pub const CAPACITY: usize = 16;

    fn entry(&mut self, beacon_id: u16, t_us: i64) -> &mut Pages {
        if let Some(i) = self.pages.iter().position(|p| p.beacon_id == beacon_id) {
            let p = &mut self.pages[i];
            p.updated_us = t_us;
            return p;
        }
        if self.pages.len() == Self::CAPACITY {
            let oldest = (0..self.pages.len())
                .min_by_key(|&i| self.pages[i].updated_us)
                .unwrap_or(0);
            self.pages.swap_remove(oldest);
        }
        self.pages.push(Pages {
            beacon_id,
            latitude: None,
            longitude: None,
            updated_us: t_us,
        });
        self.pages.last_mut().expect("just pushed")
    }

    pub fn set_latitude(&mut self, beacon_id: u16, t_us: i64, deg: f64) {
        self.entry(beacon_id, t_us).latitude = Some((t_us, deg));
    }

    pub fn set_longitude(&mut self, beacon_id: u16, t_us: i64, deg: f64) {
        self.entry(beacon_id, t_us).longitude = Some((t_us, deg));
    }

    /// Both pages of `beacon_id`, each no older than `max_age_us` at `t_us`.
    pub fn position(&self, beacon_id: u16, t_us: i64, max_age_us: i64) -> Option<(f64, f64)> {
        let p = self.pages.iter().find(|p| p.beacon_id == beacon_id)?;
        let fresh = |page: Option<(i64, f64)>| {
            page.filter(|&(tp, _)| t_us - tp <= max_age_us && tp - t_us <= max_age_us)
                .map(|(_, v)| v)
        };
        Some((fresh(p.latitude)?, fresh(p.longitude)?))
    }
}

/// Look a unit up in the configured table.
pub fn from_table(table: &[BeaconEntry], beacon_id: u16) -> Option<(f64, f64)> {
    table
        .iter()
        .find(|b| b.id == beacon_id)
        .map(|b| (b.latitude_deg, b.longitude_deg))
}

/// `v` turned counter-clockwise by `angle` (rad).
pub fn rotate(v: [f64; 2], angle: f64) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// The signed angle (rad, counter-clockwise) that turns `a` onto `b`:
/// `atan2(a x b, a . b)`: the paper's eq. (1) gives only its cosine.
pub fn rotation(a: [f64; 2], b: [f64; 2]) -> f64 {
    let cross = a[0] * b[1] - a[1] * b[0];
    let dot = a[0] * b[0] + a[1] * b[1];
    cross.atan2(dot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn rotation_sign_in_all_four_quadrants() {
        let east = [1.0, 0.0];
        // (east, north) vectors; counter-clockwise positive
        let cases = [
            ([1.0, 1.0], 45.0),     // quadrant I
            ([-1.0, 1.0], 135.0),   // quadrant II
            ([-1.0, -1.0], -135.0), // quadrant III
            ([1.0, -1.0], -45.0),   // quadrant IV
        ];
        for (b, deg) in cases {
            let got = rotation(east, b).to_degrees();
            assert!((got - deg).abs() < 1e-9, "{b:?}: {got}");
        }
        assert!((rotation([0.0, 1.0], [-1.0, 0.0]) - FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn rotate_turns_a_vector_counter_clockwise() {
        let v = rotate([2.0, 0.0], FRAC_PI_2);
        assert!((v[0]).abs() < 1e-12 && (v[1] - 2.0).abs() < 1e-12, "{v:?}");
        let a = [3.0, -1.0];
        assert!((rotation(a, rotate(a, 0.3)) - 0.3).abs() < 1e-12);
    }

    #[test]
    fn stale_or_foreign_pages_are_not_used() {
        let mut s = PageStore::default();
        s.set_latitude(7, 0, 34.7);
        s.set_longitude(7, 1_000_000, 137.7);
        s.set_latitude(8, 1_000_000, 1.0);
        assert_eq!(s.position(7, 2_000_000, 5_000_000), Some((34.7, 137.7)));
        // too old
        assert_eq!(s.position(7, 6_000_001, 5_000_000), None);
        // the pages of 8 are incomplete; 9 unknown
        assert_eq!(s.position(8, 1_000_000, 5_000_000), None);
        assert_eq!(s.position(9, 1_000_000, 5_000_000), None);
    }

    #[test]
    fn the_page_store_is_bounded() {
        let mut s = PageStore::default();
        for id in 0..1000u16 {
            s.set_latitude(id, id as i64, 0.0);
        }
        assert_eq!(s.pages.len(), PageStore::CAPACITY);
    }
}
