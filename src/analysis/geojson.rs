//! GeoJSON export of an evaluated drive, so it opens on any map (geojson.io, QGIS, Leaflet).
//!
//! One FeatureCollection (RFC 7946: WGS84, coordinates in `[longitude, latitude]` order):
//! - `kind: "estimate"` Point per DR_POSITION output, with `t_s`, `heading_deg`,
//!   `error_radius_m`, `mode` (from the DR_STATUS at the same time, null without one) and
//!   the true `error_m`;
//! - `kind: "estimate_track"` LineString of the same outputs;
//! - `kind: "truth_track"` LineString of the truth (when the truth is not empty);
//! - `kind: "fix"` Point at each fix burst, with the error just before it;
//! - `kind: "beacon"` Point per beacon, with `id` and `spoofed`.

use super::evaluate::Evaluation;
use super::truth::{BeaconSite, TruthRow};
use serde_json::{Value, json};

fn point(lon: f64, lat: f64, properties: Value) -> Value {
    json!({
        "type": "Feature",
        "geometry": { "type": "Point", "coordinates": [lon, lat] },
        "properties": properties,
    })
}

fn line(coords: Vec<[f64; 2]>, properties: Value) -> Value {
    json!({
        "type": "Feature",
        "geometry": { "type": "LineString", "coordinates": coords },
        "properties": properties,
    })
}

/// Builds the FeatureCollection (see the module docs for its features).
pub fn drive_geojson(eval: &Evaluation, truth: &[TruthRow], beacons: &[BeaconSite]) -> Value {
    let mut features = Vec::with_capacity(eval.samples.len() + beacons.len() + 8);
    for s in &eval.samples {
        features.push(point(
            s.longitude_deg,
            s.latitude_deg,
            json!({
                "kind": "estimate",
                "t_s": s.t_us as f64 * 1e-6,
                "heading_deg": s.status.map(|st| st.heading_deg),
                "error_radius_m": s.status.map(|st| st.error_radius_m),
                "mode": s.status.map(|st| st.mode),
                "error_m": s.error_m,
            }),
        ));
    }
    features.push(line(
        eval.samples
            .iter()
            .map(|s| [s.longitude_deg, s.latitude_deg])
            .collect(),
        json!({ "kind": "estimate_track" }),
    ));
    if !truth.is_empty() {
        features.push(line(
            truth
                .iter()
                .map(|r| [r.longitude_deg, r.latitude_deg])
                .collect(),
            json!({ "kind": "truth_track" }),
        ));
    }
    for &t in &eval.fix_times_us {
        // The burst's own output: the position the fix set.
        if let Some(s) = eval.samples.iter().find(|s| s.t_us == t) {
            let before = eval.fixes.iter().find(|f| f.t_us == t);
            features.push(point(
                s.longitude_deg,
                s.latitude_deg,
                json!({
                    "kind": "fix",
                    "t_s": t as f64 * 1e-6,
                    "error_before_m": before.map(|f| f.error_m),
                    "percent_before": before.map(|f| f.percent),
                }),
            ));
        }
    }
    for b in beacons {
        features.push(point(
            b.longitude_deg,
            b.latitude_deg,
            json!({ "kind": "beacon", "id": b.id, "spoofed": b.spoofed }),
        ));
    }
    json!({ "type": "FeatureCollection", "features": features })
}
