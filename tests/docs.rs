//! The documents a user reads: the bus contract (`docs/frame-contract.md`) says what the
//! DBC says, message by message and signal by signal, both ways; every link in the project's
//! Markdown points inside the repository, at something that exists.

use can_dbc::{ByteOrder, Dbc, MessageId, MultiplexIndicator, ValueType};
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn read(rel: &str) -> String {
    std::fs::read_to_string(Path::new(ROOT).join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn dbc() -> Dbc {
    Dbc::try_from(read("dbc/beacon_dr.dbc").as_str()).expect("dbc/beacon_dr.dbc parses")
}

/// One row of a signal table of the contract.
#[derive(Debug)]
struct Row {
    signal: String,
    /// `Some(page)` for `Latitude (Page 0)`.
    page: Option<u64>,
    start: u64,
    len: u64,
    signed: bool,
    multiplexor: bool,
    factor: f64,
    offset: f64,
    unit: String,
}

/// One `### 0xNNN NAME` section: the id, the name, the period (ms, 0: event) and its rows.
#[derive(Debug)]
struct Section {
    id: u32,
    name: String,
    period_ms: u64,
    rows: Vec<Row>,
}

/// `every 20 ms` / `every 1 s` in a heading: the period in ms.
fn period_in(heading: &str) -> Option<u64> {
    let rest = &heading[heading.find("every ")? + 6..];
    let mut words = rest.split_whitespace();
    let n: u64 = words.next()?.parse().ok()?;
    match words.next()?.trim_end_matches([',', ')']) {
        "ms" => Some(n),
        "s" => Some(n * 1000),
        _ => None,
    }
}

fn cells(line: &str) -> Vec<String> {
    line.replace("\\|", "\u{1}")
        .trim()
        .trim_matches('|')
        .split('|')
        .map(|c| c.trim().replace('\u{1}', "|"))
        .collect()
}

fn parse_row(line: &str) -> Row {
    let c = cells(line);
    assert_eq!(c.len(), 6, "six columns: {line}");
    let (signal, page) = match c[0].split_once(" (Page ") {
        Some((s, p)) => (
            s.to_string(),
            Some(p.trim_end_matches(')').parse().unwrap()),
        ),
        None => (c[0].clone(), None),
    };
    let (start, len) = c[1].split_once('|').expect("start|len");
    let (factor, offset) = c[3].split_once(',').expect("factor, offset");
    Row {
        signal,
        page,
        start: start.parse().unwrap(),
        len: len.parse().unwrap(),
        signed: c[2].starts_with("signed"),
        multiplexor: c[2].contains("multiplexor"),
        factor: factor.trim().parse().unwrap(),
        offset: offset.trim().parse().unwrap(),
        unit: c[4].clone(),
    }
}

fn contract() -> Vec<Section> {
    let text = read("docs/frame-contract.md");
    let mut out: Vec<Section> = Vec::new();
    let mut group_period = None;
    for line in text.lines() {
        if let Some(h) = line.strip_prefix("## ") {
            group_period = period_in(h);
        } else if let Some(h) = line.strip_prefix("### 0x") {
            let mut words = h.split_whitespace();
            let id = u32::from_str_radix(words.next().unwrap(), 16).unwrap();
            let name = words.next().unwrap().trim_end_matches(',').to_string();
            out.push(Section {
                id,
                name,
                period_ms: period_in(h).or(group_period).unwrap_or(0),
                rows: Vec::new(),
            });
        } else if line.starts_with("| ") && !line.starts_with("| signal") {
            out.last_mut()
                .expect("a table under a message heading")
                .rows
                .push(parse_row(line));
        }
    }
    out
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn the_frame_contract_document_is_the_dbc() {
    let dbc = dbc();
    let doc = contract();
    let doc_names: Vec<&str> = doc.iter().map(|s| s.name.as_str()).collect();
    let dbc_names: Vec<&str> = dbc.messages.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(
        doc_names, dbc_names,
        "docs/frame-contract.md documents every message of the DBC, in its order"
    );
    for s in &doc {
        let m = dbc.messages.iter().find(|m| m.name == s.name).unwrap();
        let what = &s.name;
        assert_eq!(m.id, MessageId::Standard(s.id as u16), "{what}: id");
        match dbc.resolved_message_attribute(m.id, "GenMsgCycleTime") {
            Some(can_dbc::AttributeValue::Uint(v)) => assert_eq!(*v, s.period_ms, "{what}: period"),
            Some(can_dbc::AttributeValue::Int(v)) => {
                assert_eq!(*v as u64, s.period_ms, "{what}: period")
            }
            other => panic!("{what}: GenMsgCycleTime {other:?}"),
        }
        let rows: Vec<&str> = s.rows.iter().map(|r| r.signal.as_str()).collect();
        let signals: Vec<&str> = m.signals.iter().map(|g| g.name.as_str()).collect();
        assert_eq!(
            rows, signals,
            "{what}: the document's rows are the DBC's signals"
        );
        for r in &s.rows {
            let g = m.signals.iter().find(|g| g.name == r.signal).unwrap();
            let what = format!("{what}.{}", r.signal);
            assert_eq!((g.start_bit, g.size), (r.start, r.len), "{what}: start|len");
            assert_eq!(g.byte_order, ByteOrder::LittleEndian, "{what}");
            assert_eq!(
                g.value_type == ValueType::Signed,
                r.signed,
                "{what}: signedness"
            );
            assert!(
                close(g.factor, r.factor) && close(g.offset, r.offset),
                "{what}: factor, offset ({}, {}) in the DBC",
                g.factor,
                g.offset
            );
            assert_eq!(g.unit, r.unit, "{what}: unit");
            let mux = match (r.multiplexor, r.page) {
                (true, _) => MultiplexIndicator::Multiplexor,
                (false, Some(p)) => MultiplexIndicator::MultiplexedSignal(p),
                (false, None) => MultiplexIndicator::Plain,
            };
            assert_eq!(g.multiplexer_indicator, mux, "{what}: multiplexing");
        }
    }
}

/// The project's Markdown files (not the build output).
fn markdown_files() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.starts_with('.') || name == "target" {
                continue;
            }
            if p.is_dir() {
                walk(&p, out);
            } else if name.ends_with(".md") {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new(ROOT), &mut out);
    out.sort();
    out
}

/// The targets of `[text](target)` links, without `#anchors`.
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        let Some(end) = rest.find(')') else { break };
        out.push(rest[..end].split('#').next().unwrap().to_string());
        rest = &rest[end..];
    }
    out
}

#[test]
fn every_link_in_the_documents_points_inside_the_repository() {
    let files = markdown_files();
    assert!(files.len() >= 5, "{files:?}");
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let rel = f.strip_prefix(ROOT).unwrap().display().to_string();
        assert!(
            !text.contains("../shared"),
            "{rel} points at ../shared, which no other clone has"
        );
        for target in links(&text) {
            if target.is_empty() || target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let path = f.parent().unwrap().join(&target);
            assert!(
                path.exists(),
                "{rel}: link to {target}, which does not exist"
            );
            let canonical = path.canonicalize().unwrap();
            assert!(
                canonical.starts_with(Path::new(ROOT).canonicalize().unwrap()),
                "{rel}: link to {target}, outside the repository"
            );
        }
    }
}

#[test]
fn the_readme_command_table_lists_every_command() {
    let readme = read("README.md");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .arg("--help")
        .output()
        .unwrap();
    let help = String::from_utf8(out.stdout).unwrap();
    let commands: Vec<&str> = help
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .collect();
    assert!(commands.len() >= 6, "{help}");
    for c in commands {
        assert!(
            readme.contains(&format!("| `beacon-dr {c}")),
            "README's command table has no row for `{c}`"
        );
    }
}
