//! Every numeric configuration key, fed hostile and plausible values: an accepted value
//! gives finite outputs on a short simulated drive through the node; a rejected one an
//! error naming the file and the key; never a panic.
//!
//! The keys are not listed here: they are discovered by walking the TOML of
//! `Config::default()` (with the optional keys set, see [`sample`]), so a key added to the
//! configuration is covered without touching this file, and `every_numeric_key_has_a_check`
//! fails until it has a line in `config::CHECKS`.

use beacon_dr::config::{BeaconEntry, CHECKS, Config};
use beacon_dr::engine::Mode;
use beacon_dr::frames::{RawFrame, decode_frame};
use beacon_dr::gateway::{GATEWAY_CHECKS, GatewayConfig, ServiceConfig};
use beacon_dr::node::{Node, Port};
use proptest::prelude::*;
use std::collections::BTreeSet;
use std::sync::OnceLock;

/// The defaults with every optional key set: an unset `Option` or an empty table has no
/// key in the TOML to discover. (A new optional key needs a value here.)
fn sample() -> Config {
    let mut c = Config::default();
    c.beacons.origin_latitude_deg = Some(34.7);
    c.beacons.origin_longitude_deg = Some(137.7);
    c.beacons.table = vec![BeaconEntry {
        id: 1,
        latitude_deg: 34.7001,
        longitude_deg: 137.7001,
    }];
    c
}

/// The service's file: the core's sections and `[gateway]`.
fn sample_document() -> toml::Table {
    let mut doc = toml::Table::try_from(sample()).unwrap();
    doc.insert(
        "gateway".into(),
        toml::Value::try_from(GatewayConfig::default()).unwrap(),
    );
    doc
}

/// A numeric leaf of the TOML: its path (table keys and array indices) and its default.
#[derive(Debug, Clone)]
struct Leaf {
    path: Vec<Seg>,
    integer: bool,
    default: f64,
}

#[derive(Debug, Clone)]
enum Seg {
    Key(String),
    Index(usize),
}

impl Leaf {
    /// The section (`beacons`) and the key (`gate_probability`).
    fn section_and_key(&self) -> (String, String) {
        let key = |s: &Seg| match s {
            Seg::Key(k) => k.clone(),
            Seg::Index(i) => i.to_string(),
        };
        (key(&self.path[0]), key(self.path.last().unwrap()))
    }

    fn in_table(&self) -> bool {
        self.path.iter().any(|s| matches!(s, Seg::Index(_)))
    }
}

fn leaves(v: &toml::Value, path: &mut Vec<Seg>, out: &mut Vec<Leaf>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                path.push(Seg::Key(k.clone()));
                leaves(v, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                path.push(Seg::Index(i));
                leaves(v, path, out);
                path.pop();
            }
        }
        toml::Value::Integer(i) => out.push(Leaf {
            path: path.clone(),
            integer: true,
            default: *i as f64,
        }),
        toml::Value::Float(f) => out.push(Leaf {
            path: path.clone(),
            integer: false,
            default: *f,
        }),
        _ => {}
    }
}

fn all_leaves() -> Vec<Leaf> {
    let mut out = Vec::new();
    leaves(
        &toml::Value::Table(sample_document()),
        &mut Vec::new(),
        &mut out,
    );
    out
}

fn set(doc: &mut toml::Value, path: &[Seg], value: toml::Value) {
    let slot = path.iter().fold(doc, |v, s| match s {
        Seg::Key(k) => &mut v[k.as_str()],
        Seg::Index(i) => &mut v[*i],
    });
    *slot = value;
}

#[test]
fn every_numeric_key_has_a_check() {
    let found: BTreeSet<String> = all_leaves()
        .iter()
        .filter(|l| !l.in_table())
        .map(|l| {
            let (s, k) = l.section_and_key();
            format!("[{s}] {k}")
        })
        .collect();
    let checked: BTreeSet<String> = CHECKS
        .iter()
        .map(|c| c.name())
        .chain(GATEWAY_CHECKS.iter().map(|c| c.name()))
        .collect();
    let unchecked: Vec<_> = found.difference(&checked).collect();
    assert!(
        unchecked.is_empty(),
        "keys without a line in CHECKS: {unchecked:?}"
    );
    let unseen: Vec<_> = checked.difference(&found).collect();
    assert!(
        unseen.is_empty(),
        "checks of keys the walk does not see (give them a value in sample()): {unseen:?}"
    );
    assert!(found.len() >= 30, "{found:?}");
}

/// The first two minutes of a simulated drive (a fix, a stop, turns).
fn short_drive() -> &'static [(i64, RawFrame)] {
    static FRAMES: OnceLock<Vec<(i64, RawFrame)>> = OnceLock::new();
    FRAMES.get_or_init(|| {
        let sc = beacon_dr::sim::scenarios::by_name("test-course").unwrap();
        let run = beacon_dr::sim::simulate(&sc, 1);
        let end = run.t0_us + 120_000_000;
        run.frames
            .iter()
            .take_while(|f| f.t_us < end)
            .map(|f| (f.t_us, f.frame))
            .collect()
    })
}

/// Runs the drive through a node with `cfg`: every output decodes, every estimate with a
/// position is finite. Returns how many estimates (every 50th frame) had a position.
fn drive_is_finite(cfg: &Config) -> Result<usize, String> {
    let mut node = Node::new(cfg);
    let mut out = Vec::new();
    let mut positions = 0;
    for (i, (t, f)) in short_drive().iter().enumerate() {
        node.handle_frame(*t, Port::Beacon, f, &mut out);
        for (_, o) in out.drain(..) {
            decode_frame(&o).map_err(|e| format!("output {o:?} does not decode: {e}"))?;
        }
        if i % 50 == 0 {
            let e = node.estimate();
            if e.mode != Mode::NoPosition {
                positions += 1;
                let values = [
                    e.east_m,
                    e.north_m,
                    e.latitude_deg,
                    e.longitude_deg,
                    e.heading_deg,
                    e.speed_mps,
                    e.error_radius_m,
                    e.distance_since_fix_m,
                    e.zero_point_mv,
                    e.sensitivity_mv_per_dps,
                    e.distance_per_pulse_m,
                ];
                if !values.iter().all(|v| v.is_finite()) {
                    return Err(format!("frame {i}: {e:?}"));
                }
            }
        }
    }
    Ok(positions)
}

#[test]
fn the_defaults_drive_to_a_position() {
    let cfg = Config::default();
    assert!(drive_is_finite(&cfg).unwrap() > 100);
    let mut node = Node::new(&cfg);
    let mut out = Vec::new();
    for (t, f) in short_drive() {
        node.handle_frame(*t, Port::Beacon, f, &mut out);
    }
    assert!(node.stats().fixes >= 1, "the short drive has a fix");
    assert!(
        node.engine_counters().zero_point_measurements >= 1,
        "and a stop"
    );
}

/// A value for a leaf: hostile (nan, inf, huge, tiny, negative, -0) or plausible
/// (the default scaled).
fn value(leaf: &Leaf) -> BoxedStrategy<toml::Value> {
    let d = leaf.default;
    let floats = prop_oneof![
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(-0.0),
        1 => Just(0.0),
        1 => Just(1e300),
        1 => Just(-1e300),
        1 => Just(1e-300),
        1 => Just(f64::MIN_POSITIVE),
        1 => -1e6..1e6f64,
        8 => (0.1..10.0f64).prop_map(move |f| d * f),
        8 => (0.9..1.1f64).prop_map(move |f| d * f),
        1 => (-10.0..-0.1f64).prop_map(move |f| d * f),
    ];
    let ints = prop_oneof![
        1 => Just(0i64),
        1 => Just(-1),
        1 => Just(i64::MAX),
        1 => Just(i64::MIN),
        1 => Just(u32::MAX as i64 + 1),
        1 => -100_000..100_000i64,
        6 => (0.0..10.0f64).prop_map(move |f| (d * f) as i64),
    ];
    if leaf.integer {
        prop_oneof![
            4 => ints.prop_map(toml::Value::Integer),
            1 => floats.prop_map(toml::Value::Float),
        ]
        .boxed()
    } else {
        prop_oneof![
            4 => floats.prop_map(toml::Value::Float),
            1 => ints.prop_map(toml::Value::Integer),
        ]
        .boxed()
    }
}

/// One or two leaves and a value for each.
fn mutations() -> impl Strategy<Value = Vec<(Leaf, toml::Value)>> {
    let all = all_leaves();
    let one = proptest::sample::select(all).prop_flat_map(|leaf| {
        let v = value(&leaf);
        (Just(leaf), v)
    });
    proptest::collection::vec(one, 1..=2)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]

    #[test]
    fn any_value_of_any_key_is_accepted_and_finite_or_rejected_by_name(changes in mutations()) {
        let mut doc = toml::Value::Table(sample_document());
        for (leaf, v) in &changes {
            set(&mut doc, &leaf.path, v.clone());
        }
        let text = toml::to_string(&doc).unwrap();
        match ServiceConfig::from_toml_str(&text, "prop.toml") {
            Ok(c) => {
                if let Err(e) = drive_is_finite(&c.core) {
                    return Err(TestCaseError::fail(format!("accepted {changes:?}, but {e}\n{text}")));
                }
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.contains("prop.toml"), "{msg}");
                // at least one of the changed keys is named, with its section
                let named = changes.iter().any(|(leaf, _)| {
                    let (section, key) = leaf.section_and_key();
                    msg.contains(&key) && msg.contains(&section)
                });
                prop_assert!(named, "{msg}\nchanges: {changes:?}");
                // and every key the message names as a problem is one that was changed (a
                // rule between keys names them all: one of them)
                for p in e.problems() {
                    let changed = changes.iter().any(|(leaf, _)| {
                        let key = leaf.section_and_key().1;
                        p.key.ends_with(&key) || p.key.split([' ', ',']).any(|w| w == key)
                    });
                    prop_assert!(changed, "{} was not changed: {msg}", p.key);
                }
            }
        }
    }
}
