//! Plots and GeoJSON are real files: well-formed SVG with many paths, PNG with its magic,
//! GeoJSON with the expected features in [lon, lat] order.

mod analysis_common;

use analysis_common::*;
use beacon_dr::analysis::evaluate::evaluate;
use beacon_dr::analysis::geojson::drive_geojson;
use beacon_dr::analysis::plot::{drive_plot, spacing_plot};
use beacon_dr::analysis::spacing::{SpacingInputs, plan};

/// A small XML well-formedness check: every tag closes in order, attributes are quoted,
/// exactly one root element. Returns the element names in document order.
fn xml_elements(text: &str) -> Vec<String> {
    let mut stack: Vec<String> = Vec::new();
    let mut names = Vec::new();
    let mut roots = 0;
    let mut rest = text;
    while let Some(start) = rest.find('<') {
        let after = &rest[start + 1..];
        if let Some(body) = after.strip_prefix("!--") {
            let end = body.find("-->").expect("unterminated comment");
            rest = &body[end + 3..];
            continue;
        }
        if after.starts_with('?') || after.starts_with('!') {
            let end = after.find('>').expect("unterminated declaration");
            rest = &after[end + 1..];
            continue;
        }
        // Find the tag's end outside quoted attribute values.
        let mut quote: Option<char> = None;
        let mut end = None;
        for (i, c) in after.char_indices() {
            match (quote, c) {
                (None, '"' | '\'') => quote = Some(c),
                (Some(q), c) if c == q => quote = None,
                (None, '>') => {
                    end = Some(i);
                    break;
                }
                (None, '<') => panic!("'<' inside a tag"),
                _ => {}
            }
        }
        let end = end.expect("unterminated tag");
        let tag = &after[..end];
        rest = &after[end + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack.pop().expect("closing tag without an open one");
            assert_eq!(open, name.trim(), "mismatched closing tag");
            continue;
        }
        let self_closing = tag.ends_with('/');
        let name: String = tag
            .trim_end_matches('/')
            .split_whitespace()
            .next()
            .expect("empty tag")
            .to_string();
        if stack.is_empty() {
            roots += 1;
        }
        names.push(name.clone());
        if !self_closing {
            stack.push(name);
        }
    }
    assert!(stack.is_empty(), "unclosed elements: {stack:?}");
    assert_eq!(roots, 1, "one root element");
    names
}

#[test]
fn the_xml_checker_can_fail() {
    assert!(std::panic::catch_unwind(|| xml_elements("<svg><g></svg>")).is_err());
    assert!(std::panic::catch_unwind(|| xml_elements("<svg a=\"1></svg>")).is_err());
    assert_eq!(
        xml_elements("<?xml version=\"1.0\"?><svg><path d=\"M0 0\"/></svg>").len(),
        2
    );
}

fn assert_png(path: &std::path::Path, min_bytes: u64) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    assert!(bytes.len() as u64 >= min_bytes, "{} bytes", bytes.len());
}

fn count(names: &[String], what: &str) -> usize {
    names.iter().filter(|n| *n == what).count()
}

#[test]
fn the_drive_plot_is_a_valid_svg_and_png_with_both_tracks() {
    let (truth, msgs) = three_fix_drive();
    let eval = evaluate(&truth, &log_of(&msgs)).unwrap();
    let dir = tempfile::tempdir().unwrap();

    let svg = dir.path().join("drive.svg");
    drive_plot(&svg, &eval, &truth, &beacons()).unwrap();
    let text = std::fs::read_to_string(&svg).unwrap();
    let names = xml_elements(&text);
    assert_eq!(names[0], "svg");
    // Tracks, 40 ErrorRadius circles, the band, fix lines, legend, axis ticks.
    let drawn = count(&names, "path") + count(&names, "polyline") + count(&names, "polygon");
    assert!(drawn >= 50, "{drawn} drawn elements");
    assert!(count(&names, "text") >= 10, "axis labels and titles");
    assert!(text.contains("truth") && text.contains("estimate"));

    let png = dir.path().join("drive.png");
    drive_plot(&png, &eval, &truth, &beacons()).unwrap();
    assert_png(&png, 20_000);
}

#[test]
fn the_spacing_plot_is_a_valid_svg_and_png_with_the_optimum_marked() {
    let p = plan(&SpacingInputs::default(), 100.0, 3000.0, 50.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let svg = dir.path().join("spacing.svg");
    spacing_plot(&svg, &p).unwrap();
    let text = std::fs::read_to_string(&svg).unwrap();
    let names = xml_elements(&text);
    assert!(count(&names, "polyline") + count(&names, "path") >= 4);
    assert!(count(&names, "circle") >= 1, "the optimum marker");
    assert!(
        text.contains(&format!("{:.0} m", p.optimal_spacing_m)),
        "the optimum is labelled"
    );
    let png = dir.path().join("spacing.png");
    spacing_plot(&png, &p).unwrap();
    assert_png(&png, 10_000);
}

#[test]
fn an_unknown_plot_extension_is_an_error() {
    let p = plan(&SpacingInputs::default(), 100.0, 3000.0, 50.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    assert!(spacing_plot(&dir.path().join("x.pdf"), &p).is_err());
}

#[test]
fn the_geojson_has_points_lines_fixes_and_beacons_in_lon_lat_order() {
    let (truth, msgs) = three_fix_drive();
    let eval = evaluate(&truth, &log_of(&msgs)).unwrap();
    let doc = drive_geojson(&eval, &truth, &beacons());
    // Round trip through text, as a map would read it.
    let v: serde_json::Value = serde_json::from_str(&doc.to_string()).unwrap();
    assert_eq!(v["type"], "FeatureCollection");
    let features = v["features"].as_array().unwrap();
    let kind = |k: &str| -> Vec<&serde_json::Value> {
        features
            .iter()
            .filter(|f| f["properties"]["kind"] == k)
            .collect()
    };
    let points = kind("estimate");
    assert_eq!(points.len(), eval.outputs);
    let p = points[0];
    assert_eq!(p["geometry"]["type"], "Point");
    let c = p["geometry"]["coordinates"].as_array().unwrap();
    // [longitude, latitude]: the drive is at 35 N 139 E.
    assert!((c[0].as_f64().unwrap() - LON0).abs() < 0.01);
    assert!((c[1].as_f64().unwrap() - LAT0).abs() < 0.01);
    for key in ["t_s", "heading_deg", "error_radius_m", "mode", "error_m"] {
        assert!(!p["properties"][key].is_null(), "property {key}");
    }
    assert_eq!(p["properties"]["mode"], 2);

    let est = kind("estimate_track");
    assert_eq!(est.len(), 1);
    assert_eq!(est[0]["geometry"]["type"], "LineString");
    assert_eq!(
        est[0]["geometry"]["coordinates"].as_array().unwrap().len(),
        eval.outputs
    );
    let tr = kind("truth_track");
    assert_eq!(tr.len(), 1);
    assert_eq!(
        tr[0]["geometry"]["coordinates"].as_array().unwrap().len(),
        truth.len()
    );
    assert_eq!(kind("fix").len(), 3);
    let b = kind("beacon");
    assert_eq!(b.len(), 3);
    assert_eq!(b[1]["properties"]["id"], 2);
}

#[test]
fn evaluate_writes_plot_and_geojson_files_from_the_command_line() {
    let (truth, msgs) = three_fix_drive();
    let dir = tempfile::tempdir().unwrap();
    let truth_path = dir.path().join("truth.csv");
    beacon_dr::sim::truth::write_truth_csv(&truth_path, &truth).unwrap();
    beacon_dr::sim::truth::write_beacons_csv(&dir.path().join("beacons.csv"), &beacons()).unwrap();
    let log_path = dir.path().join("out.log");
    {
        let mut enc = beacon_dr::frames::Encoder::new();
        let mut w =
            beacon_dr::candump::Writer::new(std::fs::File::create(&log_path).unwrap(), "can0");
        for (t, m) in &msgs {
            w.write(*t, &enc.encode(m)).unwrap();
        }
        w.flush().unwrap();
    }
    let (png, geo) = (dir.path().join("d.png"), dir.path().join("d.geojson"));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args(["evaluate", "--truth"])
        .arg(&truth_path)
        .arg(&log_path)
        .arg("--plot")
        .arg(&png)
        .arg("--geojson")
        .arg(&geo)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_png(&png, 20_000);
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&geo).unwrap()).unwrap();
    // beacons.csv beside the truth was picked up.
    let beacons = v["features"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["properties"]["kind"] == "beacon")
        .count();
    assert_eq!(beacons, 3);
}
