//! What the engine knows about roadside units: positions learnt from BEACON_INFO pages
//! (or the configured table), and the record of each unit's last passage.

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

/// The path as integrated from the gyro alone (never reset by fixes, never rotated by
/// alignments), with the integrals that say how a sensitivity error would bend it: for the
/// paper's closure-error minimisation in closed form.
///
/// A relative sensitivity error `e` scales every integrated turn `psi_i` by `1 + e`;
/// undoing it moves each step `d_i` by `e * psi_i * J d_i`, so the closure of a loop is
/// `C(e) = C0 + e * G` with `G = sum (psi_i - psi_0) J d_i`, and `|C|` is smallest at
/// `e = -(C0 . G) / |G|^2`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoopTrack {
    pub pos: [f64; 2],
    /// sum of psi_i * J d_i
    m: [f64; 2],
    /// sum of J d_i
    q: [f64; 2],
}

impl LoopTrack {
    /// A step `d` (east, north in the gyro-only frame) taken at integrated turn `psi`.
    pub fn step(&mut self, d: [f64; 2], psi: f64) {
        let jd = [d[1], -d[0]];
        self.pos[0] += d[0];
        self.pos[1] += d[1];
        self.q[0] += jd[0];
        self.q[1] += jd[1];
        self.m[0] += psi * jd[0];
        self.m[1] += psi * jd[1];
    }

    /// The closure `C0` since `earlier` (taken at turn `psi0`) and its gain `G`.
    pub fn closure_since(&self, earlier: &LoopTrack, psi0: f64) -> ([f64; 2], [f64; 2]) {
        let c0 = [self.pos[0] - earlier.pos[0], self.pos[1] - earlier.pos[1]];
        let g = [
            self.m[0] - earlier.m[0] - psi0 * (self.q[0] - earlier.q[0]),
            self.m[1] - earlier.m[1] - psi0 * (self.q[1] - earlier.q[1]),
        ];
        (c0, g)
    }
}

/// The engine's integrals at a passage of a unit, for the sensitivity calibration when
/// the same unit is passed again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Passage {
    pub beacon_id: u16,
    pub t_us: i64,
    /// Integrated turn (rad, counter-clockwise), alignment rotations excluded.
    pub turn_rad: f64,
    /// Integral of (voltage - zero point) over time (mV s).
    pub turn_mv_s: f64,
    /// The gyro-only path at the passage.
    pub track: LoopTrack,
    /// The sensitivity in use at the passage: the position closure assumes one
    /// sensitivity over the whole loop.
    pub sensitivity: f64,
}

/// The last passage of each recently passed unit (bounded).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Passages {
    list: Vec<Passage>,
}

impl Passages {
    pub const CAPACITY: usize = 32;

    pub fn get(&self, beacon_id: u16) -> Option<Passage> {
        self.list.iter().copied().find(|p| p.beacon_id == beacon_id)
    }

    /// True if every recorded passage was made with sensitivity `s` (or none is recorded).
    pub fn all_recorded_with(&self, s: f64) -> bool {
        self.list.iter().all(|p| p.sensitivity == s)
    }

    pub fn record(&mut self, p: Passage) {
        self.list.retain(|q| q.beacon_id != p.beacon_id);
        if self.list.len() == Self::CAPACITY {
            self.list.remove(0);
        }
        self.list.push(p);
    }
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

    /// A sensitivity error bends a curved chord; the loop's `e` and the chord's gain `G`
    /// straighten it (what the heading alignment does when a fix closes a loop too).
    #[test]
    fn a_chord_bent_by_a_sensitivity_error_is_straightened_by_the_loops_e() {
        let e = 0.03; // integrated turn = true turn x (1 + e)
        let start = LoopTrack::default();
        let mut track = start;
        let mut truth = [0.0; 2];
        let step = 0.5;
        // 500 m: a 90-degree left turn on a 100 m radius, then straight on
        for i in 0..1000 {
            let psi = (f64::from(i) * step / 100.0).min(FRAC_PI_2);
            let psi_integrated = psi * (1.0 + e);
            truth[0] += step * psi.cos();
            truth[1] += step * psi.sin();
            track.step(
                [step * psi_integrated.cos(), step * psi_integrated.sin()],
                psi_integrated,
            );
        }
        let (chord, g) = track.closure_since(&start, 0.0);
        let bent = rotation(chord, truth);
        let phi = rotation(chord, [chord[0] + e * g[0], chord[1] + e * g[1]]);
        let straightened = rotation(rotate(chord, phi), truth);
        assert!(
            bent.abs().to_degrees() > 1.0,
            "bent by {}",
            bent.to_degrees()
        );
        assert!(
            straightened.abs() < 0.05 * bent.abs(),
            "bent {} deg, straightened {} deg",
            bent.to_degrees(),
            straightened.to_degrees()
        );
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
