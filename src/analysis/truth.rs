//! The simulator's ground truth as evaluation sees it: the rows and readers are the
//! simulator's own ([`crate::sim::truth`]: `truth.csv` and `beacons.csv`, strict readers,
//! exact microsecond time), re-exported here so analysis code has one place to import from,
//! plus the angle helper evaluation needs.

pub use crate::sim::truth::{
    BeaconSite, TruthFileError, TruthRow, read_beacons_csv, read_truth_any, read_truth_csv,
    read_truth_file, truth_at,
};

/// An angle difference wrapped to (-180, 180].
pub fn wrap_deg(d: f64) -> f64 {
    let w = d.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_keeps_the_sign_of_the_short_arc() {
        assert_eq!(wrap_deg(350.0), -10.0);
        assert_eq!(wrap_deg(-350.0), 10.0);
        assert_eq!(wrap_deg(10.0), 10.0);
        assert_eq!(wrap_deg(180.0), 180.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
    }
}
