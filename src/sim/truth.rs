//! The simulator's ground truth files: `truth.csv` (the true track, on the log's clock) and
//! `beacons.csv` (where the roadside units stand), with writers and strict readers.
//!
//! `truth.csv` header (fixed, consumed by `beacon-dr evaluate`):
//! `time_s,east_m,north_m,heading_deg,speed_mps,latitude_deg,longitude_deg,distance_m`.
//! `time_s` has exactly 6 decimals and is read back to the microsecond without going through
//! a float, so a truth row and a log frame stamped at the same instant compare equal.

use std::fmt::Write as _;
use std::io::{BufRead, Write};
use std::path::Path;

/// The header of `truth.csv`.
pub const TRUTH_HEADER: &str =
    "time_s,east_m,north_m,heading_deg,speed_mps,latitude_deg,longitude_deg,distance_m";
/// The header of `beacons.csv`.
pub const BEACONS_HEADER: &str = "id,latitude_deg,longitude_deg,east_m,north_m,spoofed";

/// The true state of the car at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    /// Log clock, microseconds since the Unix epoch (the same clock as the frames).
    pub t_us: i64,
    /// Position of the car (its beacon receiver) in the scenario's local plane, metres.
    pub east_m: f64,
    pub north_m: f64,
    /// Direction of the car's nose, clockwise from true north, [0, 360).
    pub heading_deg: f64,
    /// Speed over ground (m/s, >= 0, also while reversing).
    pub speed_mps: f64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    /// Path length the car has rolled since the start (reversing counts too), metres.
    pub distance_m: f64,
}

/// A roadside unit: where it stands, and whether it is a spoofer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeaconSite {
    pub id: u16,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub east_m: f64,
    pub north_m: f64,
    /// A spoofed beacon announces (and is listed at) a position far from where the car is
    /// when its passage is reported; a plausibility gate must reject it.
    pub spoofed: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum TruthFileError {
    #[error("{path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Output(#[from] crate::outfile::OutputError),
    #[error("{path}: the file is empty (a table starts with its header `{expected}`)")]
    Empty {
        path: String,
        expected: &'static str,
    },
    #[error("{path}: header is `{found}`, expected `{expected}`")]
    Header {
        path: String,
        found: String,
        expected: &'static str,
    },
    #[error("{path}:{line}: {message}")]
    Row {
        path: String,
        line: usize,
        message: String,
    },
}

/// Formats microseconds as seconds with exactly 6 decimals (`1700000000.000500`).
pub fn format_time_us(t_us: i64) -> String {
    let sign = if t_us < 0 { "-" } else { "" };
    let a = t_us.unsigned_abs();
    format!("{sign}{}.{:06}", a / 1_000_000, a % 1_000_000)
}

/// Parses seconds with up to 6 decimals into microseconds, exactly.
pub fn parse_time_us(s: &str) -> Option<i64> {
    let (neg, s) = match s.strip_prefix('-') {
        Some(r) => (true, r),
        None => (false, s),
    };
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.is_empty()
        || frac.len() > 6
        || !int.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    let whole: i64 = int.parse().ok()?;
    let mut micro: i64 = if frac.is_empty() {
        0
    } else {
        frac.parse().ok()?
    };
    for _ in frac.len()..6 {
        micro *= 10;
    }
    let v = whole.checked_mul(1_000_000)?.checked_add(micro)?;
    Some(if neg { -v } else { v })
}

/// Writes `truth.csv` rows (with the header).
pub fn write_truth<W: Write>(mut w: W, rows: &[TruthRow]) -> std::io::Result<()> {
    let mut line = String::with_capacity(128);
    writeln!(w, "{TRUTH_HEADER}")?;
    for r in rows {
        line.clear();
        let _ = writeln!(
            line,
            "{},{:.4},{:.4},{:.4},{:.4},{:.9},{:.9},{:.4}",
            format_time_us(r.t_us),
            r.east_m,
            r.north_m,
            r.heading_deg,
            r.speed_mps,
            r.latitude_deg,
            r.longitude_deg,
            r.distance_m
        );
        w.write_all(line.as_bytes())?;
    }
    w.flush()
}

fn io_err(path: &Path, source: std::io::Error) -> TruthFileError {
    TruthFileError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Writes a file through [`crate::outfile::OutFile`]: complete or not at all.
fn write_file(
    path: &Path,
    write: impl FnOnce(std::io::BufWriter<&mut crate::outfile::OutFile>) -> std::io::Result<()>,
) -> Result<(), TruthFileError> {
    let mut out = crate::outfile::OutFile::create(path, &[], crate::outfile::Kind::Data, true)?;
    write(std::io::BufWriter::new(&mut out)).map_err(|e| out.error(e))?;
    Ok(out.commit()?)
}

pub fn write_truth_csv(path: &Path, rows: &[TruthRow]) -> Result<(), TruthFileError> {
    write_file(path, |w| write_truth(w, rows))
}

/// A row of a truth or beacons CSV is some tens of bytes; a "line" longer than this (a
/// binary file, `/dev/zero`) is an error rather than read whole.
const MAX_ROW_BYTES: u64 = 64 * 1024;

/// The lines of `r` without their line breaks, each at most [`MAX_ROW_BYTES`].
fn capped_lines<R: BufRead>(mut r: R) -> impl Iterator<Item = std::io::Result<String>> {
    std::iter::from_fn(move || {
        let mut line = String::new();
        match std::io::Read::take(std::io::Read::by_ref(&mut r), MAX_ROW_BYTES + 1)
            .read_line(&mut line)
        {
            Ok(0) => None,
            Ok(_) if line.len() as u64 > MAX_ROW_BYTES && !line.ends_with('\n') => {
                Some(Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("a line of more than {MAX_ROW_BYTES} bytes: not a CSV of rows"),
                )))
            }
            Ok(_) => {
                if line.ends_with('\n') {
                    line.pop();
                    if line.ends_with('\r') {
                        line.pop();
                    }
                }
                Some(Ok(line))
            }
            Err(e) => Some(Err(e)),
        }
    })
}

/// Makes a row's error (its path and line already filled in).
type RowError<'a> = &'a dyn Fn(String) -> TruthFileError;

/// Reads a CSV with the exact `header` and rows of `n_fields` comma-separated fields,
/// each turned into a `T` by `parse`; blank lines are skipped, errors name the line.
fn read_rows<R: BufRead, T>(
    r: R,
    path: &str,
    header: &'static str,
    n_fields: usize,
    mut parse: impl FnMut(&[&str], RowError) -> Result<T, TruthFileError>,
) -> Result<Vec<T>, TruthFileError> {
    let mut out = Vec::new();
    let mut empty = true;
    for (i, line) in capped_lines(r).enumerate() {
        let line = line.map_err(|e| TruthFileError::Io {
            path: path.into(),
            source: e,
        })?;
        let line = line.trim_end();
        empty = false;
        if i == 0 {
            if line != header {
                let mut found: String = line.chars().take(80).collect();
                if found.len() < line.len() {
                    found.push_str("...");
                }
                return Err(TruthFileError::Header {
                    path: path.into(),
                    found,
                    expected: header,
                });
            }
            continue;
        }
        if line.is_empty() {
            continue;
        }
        let bad = |message: String| TruthFileError::Row {
            path: path.into(),
            line: i + 1,
            message,
        };
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != n_fields {
            return Err(bad(format!("{} fields, expected {n_fields}", f.len())));
        }
        out.push(parse(&f, &bad)?);
    }
    if empty {
        // an empty file is not a table without rows: it was never written as one
        return Err(TruthFileError::Empty {
            path: path.into(),
            expected: header,
        });
    }
    Ok(out)
}

/// A finite number, or the row's error.
fn number(s: &str, bad: RowError) -> Result<f64, TruthFileError> {
    s.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| bad(format!("bad number `{s}`")))
}

/// Reads `truth.csv` (strict: the exact header, every row complete and finite).
pub fn read_truth<R: BufRead>(r: R, path: &str) -> Result<Vec<TruthRow>, TruthFileError> {
    let out = read_rows(r, path, TRUTH_HEADER, 8, |f, bad| {
        Ok(TruthRow {
            t_us: parse_time_us(f[0]).ok_or_else(|| bad(format!("bad time `{}`", f[0])))?,
            east_m: number(f[1], bad)?,
            north_m: number(f[2], bad)?,
            heading_deg: number(f[3], bad)?,
            speed_mps: number(f[4], bad)?,
            latitude_deg: number(f[5], bad)?,
            longitude_deg: number(f[6], bad)?,
            distance_m: number(f[7], bad)?,
        })
    })?;
    if out.is_empty() && !path.is_empty() {
        // an empty truth is legal to write but useless to read; say so.
        return Err(TruthFileError::Row {
            path: path.into(),
            line: 1,
            message: "no rows".into(),
        });
    }
    Ok(out)
}

pub fn read_truth_csv(path: &Path) -> Result<Vec<TruthRow>, TruthFileError> {
    let f = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    read_truth(std::io::BufReader::new(f), &path.display().to_string())
}

/// Reads a truth file in either format, told apart by its header:
/// - the simulator's `truth.csv` ([`TRUTH_HEADER`], strict: [`read_truth`]);
/// - a recorded drive's reference track, columns found by name: `t` (or `time_s`),
///   `lat`/`lon` (or `latitude_deg`/`longitude_deg`) required; `heading_deg`, `speed_mps`
///   and `distance_m` used where present. `east_m`/`north_m` are recomputed from lat/lon
///   in the tangent plane at the first row (the plane the rest of the project uses); the
///   path length is the sum of the steps between rows where there is no `distance_m`, the
///   heading the direction of the next step where there is no `heading_deg`, the speed
///   the step over its time where there is no `speed_mps`. This is the comma2k19 pack's
///   `t,lat,lon,east_m,north_m,heading_deg,speed_mps`.
///
/// Rows must be in time order (strictly increasing `t`).
pub fn read_truth_any<R: BufRead>(r: R, path: &str) -> Result<Vec<TruthRow>, TruthFileError> {
    let mut lines = capped_lines(r);
    let header = match lines.next() {
        Some(l) => l.map_err(|e| TruthFileError::Io {
            path: path.into(),
            source: e,
        })?,
        None => {
            return Err(TruthFileError::Empty {
                path: path.into(),
                expected: "t,lat,lon,... or the simulator's time_s,...",
            });
        }
    };
    let header = header.trim_end().trim_start_matches('\u{feff}').to_string();
    if header == TRUTH_HEADER {
        let text = std::iter::once(Ok(header))
            .chain(lines)
            .collect::<Result<Vec<String>, _>>()
            .map_err(|e| TruthFileError::Io {
                path: path.into(),
                source: e,
            })?
            .join("\n");
        return read_truth(text.as_bytes(), path);
    }
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |aliases: &[&str]| names.iter().position(|n| aliases.contains(n));
    let (Some(ct), Some(clat), Some(clon)) = (
        col(&["t", "time_s"]),
        col(&["lat", "latitude_deg"]),
        col(&["lon", "longitude_deg"]),
    ) else {
        return Err(TruthFileError::Header {
            path: path.into(),
            found: header.clone(),
            expected: "time_s,east_m,north_m,heading_deg,speed_mps,latitude_deg,longitude_deg,distance_m (the simulator's truth.csv), or a recorded drive's columns t, lat, lon (heading_deg, speed_mps, distance_m optional)",
        });
    };
    let (ch, cs, cd) = (
        col(&["heading_deg"]),
        col(&["speed_mps"]),
        col(&["distance_m"]),
    );
    let mut rows: Vec<TruthRow> = Vec::new();
    let mut plane: Option<crate::geo::LocalFrame> = None;
    for (i, line) in lines.enumerate() {
        let line = line.map_err(|e| TruthFileError::Io {
            path: path.into(),
            source: e,
        })?;
        let line = line.trim_end();
        if line.is_empty() {
            continue;
        }
        let n = i + 2;
        let bad = |message: String| TruthFileError::Row {
            path: path.into(),
            line: n,
            message,
        };
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != names.len() {
            return Err(bad(format!("{} fields, expected {}", f.len(), names.len())));
        }
        let t_us = parse_time_us(f[ct]).ok_or_else(|| bad(format!("bad time `{}`", f[ct])))?;
        let lat = number(f[clat], &bad)?;
        let lon = number(f[clon], &bad)?;
        if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
            return Err(bad(format!(
                "latitude/longitude out of range: {lat}, {lon}"
            )));
        }
        let opt = |c: Option<usize>| -> Result<Option<f64>, TruthFileError> {
            c.map(|c| number(f[c], &bad)).transpose()
        };
        let plane = plane.get_or_insert_with(|| crate::geo::LocalFrame::new(lat, lon));
        let (east_m, north_m) = plane.to_local(lat, lon);
        if let Some(prev) = rows.last()
            && t_us <= prev.t_us
        {
            return Err(bad(format!(
                "time {} is not after the previous row's",
                f[ct]
            )));
        }
        rows.push(TruthRow {
            t_us,
            east_m,
            north_m,
            heading_deg: opt(ch)?.unwrap_or(f64::NAN),
            speed_mps: opt(cs)?.unwrap_or(f64::NAN),
            latitude_deg: lat,
            longitude_deg: lon,
            distance_m: opt(cd)?.unwrap_or(f64::NAN),
        });
    }
    if rows.is_empty() {
        return Err(TruthFileError::Row {
            path: path.into(),
            line: 1,
            message: "no rows".into(),
        });
    }
    // fill what the file does not give from the track itself
    let mut dist = 0.0;
    for i in 0..rows.len() {
        if i > 0 {
            let (a, b) = (rows[i - 1], rows[i]);
            dist += (b.east_m - a.east_m).hypot(b.north_m - a.north_m);
        }
        let next = rows.get(i + 1).copied();
        let prev = i.checked_sub(1).map(|j| rows[j]);
        let r = &mut rows[i];
        if cd.is_none() {
            r.distance_m = dist;
        }
        let step = match (prev, next) {
            (_, Some(b)) => Some((*r, b)),
            (Some(a), None) => Some((a, *r)),
            _ => None,
        };
        if let Some((a, b)) = step {
            let (de, dn) = (b.east_m - a.east_m, b.north_m - a.north_m);
            if ch.is_none() {
                r.heading_deg = if de == 0.0 && dn == 0.0 {
                    0.0
                } else {
                    de.atan2(dn).to_degrees().rem_euclid(360.0)
                };
            }
            if cs.is_none() {
                r.speed_mps = de.hypot(dn) / ((b.t_us - a.t_us) as f64 * 1e-6);
            }
        } else {
            if ch.is_none() {
                r.heading_deg = 0.0;
            }
            if cs.is_none() {
                r.speed_mps = 0.0;
            }
        }
    }
    Ok(rows)
}

/// [`read_truth_any`] of a file.
///
/// A last line cut off (no newline at the end, and not a row: a logger stopped in the
/// middle of writing it) is left out with a warning; every other bad row is an error.
pub fn read_truth_file(path: &Path) -> Result<Vec<TruthRow>, TruthFileError> {
    let shown = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    if !f.metadata().is_ok_and(|m| m.is_file()) {
        // a device or a pipe (`/dev/zero`, `<(...)`): read as a stream, in bounded memory
        return read_truth_any(std::io::BufReader::new(f), &shown);
    }
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut std::io::BufReader::new(f), &mut bytes)
        .map_err(|e| io_err(path, e))?;
    match read_truth_any(&bytes[..], &shown) {
        Err(TruthFileError::Row { line, message, .. })
            if !bytes.is_empty()
                && !bytes.ends_with(b"\n")
                && line == bytes.iter().filter(|&&b| b == b'\n').count() + 1 =>
        {
            let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            let rows = read_truth_any(&bytes[..complete], &shown)?;
            tracing::warn!(
                "{shown}:{line}: the last line is cut off (no newline at its end; {message}): left out"
            );
            Ok(rows)
        }
        read => read,
    }
}

/// Writes `beacons.csv`.
pub fn write_beacons<W: Write>(mut w: W, sites: &[BeaconSite]) -> std::io::Result<()> {
    writeln!(w, "{BEACONS_HEADER}")?;
    for b in sites {
        writeln!(
            w,
            "{},{:.9},{:.9},{:.4},{:.4},{}",
            b.id, b.latitude_deg, b.longitude_deg, b.east_m, b.north_m, b.spoofed
        )?;
    }
    w.flush()
}

pub fn write_beacons_csv(path: &Path, sites: &[BeaconSite]) -> Result<(), TruthFileError> {
    write_file(path, |w| write_beacons(w, sites))
}

pub fn read_beacons<R: BufRead>(r: R, path: &str) -> Result<Vec<BeaconSite>, TruthFileError> {
    read_rows(r, path, BEACONS_HEADER, 6, |f, bad| {
        Ok(BeaconSite {
            id: f[0]
                .parse()
                .map_err(|_| bad(format!("bad id `{}`", f[0])))?,
            latitude_deg: number(f[1], bad)?,
            longitude_deg: number(f[2], bad)?,
            east_m: number(f[3], bad)?,
            north_m: number(f[4], bad)?,
            spoofed: f[5]
                .parse()
                .map_err(|_| bad(format!("bad flag `{}`", f[5])))?,
        })
    })
}

pub fn read_beacons_csv(path: &Path) -> Result<Vec<BeaconSite>, TruthFileError> {
    let f = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    read_beacons(std::io::BufReader::new(f), &path.display().to_string())
}

/// The truth at time `t_us`, linearly interpolated between rows (heading along the shorter
/// arc). `None` outside the rows' time span.
pub fn truth_at(rows: &[TruthRow], t_us: i64) -> Option<TruthRow> {
    let i = rows.partition_point(|r| r.t_us <= t_us);
    if i == 0 {
        return None;
    }
    let a = rows[i - 1];
    if a.t_us == t_us {
        return Some(a);
    }
    let b = *rows.get(i)?;
    let f = (t_us - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
    let lerp = |x: f64, y: f64| x + f * (y - x);
    let dh = (b.heading_deg - a.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
    Some(TruthRow {
        t_us,
        east_m: lerp(a.east_m, b.east_m),
        north_m: lerp(a.north_m, b.north_m),
        heading_deg: (a.heading_deg + f * dh).rem_euclid(360.0),
        speed_mps: lerp(a.speed_mps, b.speed_mps),
        latitude_deg: lerp(a.latitude_deg, b.latitude_deg),
        longitude_deg: lerp(a.longitude_deg, b.longitude_deg),
        distance_m: lerp(a.distance_m, b.distance_m),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t_us: i64, h: f64) -> TruthRow {
        TruthRow {
            t_us,
            east_m: 1.25,
            north_m: -3.5,
            heading_deg: h,
            speed_mps: 8.0,
            latitude_deg: 34.700001234,
            longitude_deg: 137.700005678,
            distance_m: 12.5,
        }
    }

    #[test]
    fn time_formats_and_parses_exactly() {
        assert_eq!(format_time_us(1_700_000_000_000_500), "1700000000.000500");
        assert_eq!(
            parse_time_us("1700000000.000500"),
            Some(1_700_000_000_000_500)
        );
        assert_eq!(parse_time_us("1.5"), Some(1_500_000));
        assert_eq!(parse_time_us("1.1234567"), None);
        assert_eq!(parse_time_us("x"), None);
    }

    #[test]
    fn truth_csv_round_trips() {
        let rows = vec![
            row(1_700_000_000_000_000, 359.5),
            row(1_700_000_000_050_000, 0.5),
        ];
        let mut buf = Vec::new();
        write_truth(&mut buf, &rows).unwrap();
        let text = String::from_utf8(buf.clone()).unwrap();
        assert!(text.starts_with(TRUTH_HEADER));
        assert!(text.contains("\n1700000000.050000,"));
        let back = read_truth(&buf[..], "t").unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1].t_us, rows[1].t_us);
        assert!((back[0].latitude_deg - rows[0].latitude_deg).abs() < 1e-9);
    }

    #[test]
    fn a_bad_row_names_its_line() {
        let text = format!("{TRUTH_HEADER}\n1.0,1,2,3,4,5,6,7\n2.0,1,2,3,x,5,6,7\n");
        match read_truth(text.as_bytes(), "t") {
            Err(TruthFileError::Row { line: 3, .. }) => {}
            other => panic!("{other:?}"),
        }
    }

    /// A logger stopped in the middle of a row: that row is left out; a bad row elsewhere,
    /// or a bad last row that ends with its newline, is still an error.
    #[test]
    fn a_last_line_cut_off_is_left_out_and_other_bad_rows_are_errors() {
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("truth.csv");
        let read = |text: &str| {
            std::fs::write(&path, text).unwrap();
            read_truth_file(&path)
        };
        let good = "t,lat,lon\n0.0,34.7,137.7\n1.0,34.70001,137.7\n";
        for cut in ["2.0,34.7000", "2.0,", "2"] {
            let rows = read(&format!("{good}{cut}")).unwrap();
            assert_eq!(rows.len(), 2, "{cut}");
        }
        assert!(matches!(
            read(&format!("{good}2.0,34.7000\n")),
            Err(TruthFileError::Row { line: 4, .. })
        ));
        assert!(matches!(
            read("t,lat,lon\n0.0,34.7\n1.0,34.70001,137.7"),
            Err(TruthFileError::Row { line: 2, .. })
        ));
        // the simulator's format too
        let mut buf = Vec::new();
        write_truth(&mut buf, &[row(1_000_000, 3.0), row(2_000_000, 4.0)]).unwrap();
        let mut text = String::from_utf8(buf).unwrap();
        text.push_str("3.0,1,2");
        assert_eq!(read(&text).unwrap().len(), 2);
    }

    #[test]
    fn a_recorded_drive_truth_is_read_by_column_names() {
        let text = "t,lat,lon,east_m,north_m,heading_deg,speed_mps\n\
                    1533226488.397000,37.721000009,-122.472299089,0.000,0.000,1.4078,7.9420\n\
                    1533226488.447008,37.721003592,-122.472298922,0.015,0.398,1.4175,8.0158\n";
        let rows = read_truth_any(text.as_bytes(), "pack").unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].t_us, 1_533_226_488_447_008);
        assert_eq!(rows[0].heading_deg, 1.4078);
        // east/north recomputed in the plane at the first row, and the path length
        assert!(
            (rows[1].north_m - 0.398).abs() < 0.002,
            "{}",
            rows[1].north_m
        );
        assert!((rows[1].distance_m - 0.398).abs() < 0.002);
        // the simulator's own format still goes through the strict reader
        let mut buf = Vec::new();
        write_truth(&mut buf, &[row(1_000_000, 3.0), row(2_000_000, 4.0)]).unwrap();
        assert_eq!(read_truth_any(&buf[..], "sim").unwrap().len(), 2);
        // minimal columns: heading and speed from the track
        let text = "t,lat,lon\n0.0,34.7,137.7\n1.0,34.70001,137.7\n";
        let rows = read_truth_any(text.as_bytes(), "min").unwrap();
        let h = rows[0].heading_deg;
        assert!(h.min(360.0 - h) < 1e-6, "{h}");
        assert!(
            (rows[0].speed_mps - 1.109).abs() < 0.01,
            "{}",
            rows[0].speed_mps
        );
        // errors name the line
        let text = "t,lat,lon\n0.0,34.7,137.7\n0.0,34.7,137.7\n";
        assert!(matches!(
            read_truth_any(text.as_bytes(), "x"),
            Err(TruthFileError::Row { line: 3, .. })
        ));
        assert!(matches!(
            read_truth_any("time,x,y\n".as_bytes(), "x"),
            Err(TruthFileError::Header { .. })
        ));
    }

    #[test]
    fn beacons_csv_round_trips() {
        let b = vec![BeaconSite {
            id: 7,
            latitude_deg: 34.7,
            longitude_deg: 137.7,
            east_m: 0.0,
            north_m: 0.0,
            spoofed: true,
        }];
        let mut buf = Vec::new();
        write_beacons(&mut buf, &b).unwrap();
        assert_eq!(read_beacons(&buf[..], "b").unwrap(), b);
        // a header without rows is a table of no beacons; an empty file is refused
        let header = format!("{BEACONS_HEADER}\n");
        assert_eq!(read_beacons(header.as_bytes(), "b").unwrap(), vec![]);
        let empty = read_beacons(&b""[..], "beacons.csv").unwrap_err();
        assert!(matches!(empty, TruthFileError::Empty { .. }));
        assert!(
            empty
                .to_string()
                .starts_with("beacons.csv: the file is empty"),
            "{empty}"
        );
    }

    #[test]
    fn interpolation_takes_the_short_way_round_north() {
        let rows = vec![row(0, 359.0), row(100, 1.0)];
        let m = truth_at(&rows, 50).unwrap();
        assert!(
            m.heading_deg.abs() < 1e-9 || (m.heading_deg - 360.0).abs() < 1e-9,
            "{}",
            m.heading_deg
        );
        assert!(truth_at(&rows, -1).is_none() && truth_at(&rows, 101).is_none());
        assert_eq!(truth_at(&rows, 100).unwrap().heading_deg, 1.0);
    }
}
