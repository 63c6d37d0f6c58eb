//! NMEA 0183 sentences of the dead-reckoned position, for the telematics stack (gpsd, fleet
//! trackers, maps). Pure: std and the frame types only; no I/O, no clock, and no allocation
//! per sentence (one reused buffer). The live service serves them over TCP
//! (`[nmea] listen`), `beacon-dr replay --nmea FILE` writes them for a recorded drive: both
//! from the same output frames, so they are the same sentences.
//!
//! Each output epoch (every `[output] period_ms`, and at a fix) gives, in this order:
//!
//! | sentence | what | dead reckoning, as u-blox's DR receivers flag it |
//! |---|---|---|
//! | GGA | time, position, HDOP | quality 6 (estimated); 0 and empty position before the first fix; HDOP = ErrorRadius / [`UERE_95_M`] |
//! | RMC | time, status, position, speed, course, date | mode indicator E; status A once the heading is aligned, V while it is not (one beacon only: "user limits exceeded") or before any fix (mode N) |
//! | VTG | course, speed | mode E (N without a position) |
//! | HDT | true heading | empty before the heading is aligned |
//! | GST | position standard deviations | from the estimator's covariance (DR_ACCURACY) when the epoch has one, else from ErrorRadius (see [`PositionSigma`]) |
//!
//! UTC is the input clock (the node's time, Unix microseconds): the kernel's receive stamps
//! live, the log's stamps in replay. Talker `GP`; checksums per NMEA 0183 (XOR of the bytes
//! between `$` and `*`).
use crate::frames::{Message, RawFrame, decode_frame};
use std::fmt::Write;

/// One epoch's estimate, everything the sentences carry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    /// Input clock, Unix microseconds (UTC).
    pub t_us: i64,
    /// Latitude, longitude (degrees, WGS84); None before the first fix.
    pub position: Option<(f64, f64)>,
    /// Clockwise from true north, degrees.
    pub heading_deg: f64,
    pub speed_mps: f64,
    /// DR_STATUS.Mode: 0 no position, 1 one beacon (heading not aligned), 2 aligned, 3 calibrated.
    pub mode: u8,
    /// 95 % horizontal error radius (m).
    pub error_radius_m: f64,
    /// The estimator's position uncertainty when it reports one; None: from the radius.
    pub sigma: Option<PositionSigma>,
}

/// Horizontal position uncertainty, 1 sigma, as GST carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionSigma {
    /// Standard deviations along north (latitude) and east (longitude), m.
    pub north_m: f64,
    pub east_m: f64,
    /// The error ellipse: semi-major and semi-minor axes (1 sigma, m), orientation of the
    /// major axis in degrees clockwise from true north, [0, 180).
    pub major_m: f64,
    pub minor_m: f64,
    pub orientation_deg: f64,
}

/// The 95 % radius of a circular 2-D normal is sigma * sqrt(-2 ln 0.05) = 2.4477 sigma.
pub const R95_PER_SIGMA: f64 = 2.447_746_830_680_816;

impl PositionSigma {
    /// From an east/north covariance (m^2): the estimator's own uncertainty.
    pub fn from_covariance(c_ee: f64, c_en: f64, c_nn: f64) -> Self {
        let mean = 0.5 * (c_ee + c_nn);
        let d = (0.25 * (c_ee - c_nn).powi(2) + c_en * c_en).sqrt();
        let (l1, l2) = ((mean + d).max(0.0), (mean - d).max(0.0));
        // major-axis direction (east, north) = (c_en, l1 - c_ee) or (l1 - c_nn, c_en)
        let (e, n) = if (l1 - c_ee).abs() + c_en.abs() > (l1 - c_nn).abs() + c_en.abs() {
            (c_en, l1 - c_ee)
        } else {
            (l1 - c_nn, c_en)
        };
        let orientation = if e == 0.0 && n == 0.0 {
            0.0
        } else {
            e.atan2(n).to_degrees().rem_euclid(180.0)
        };
        Self {
            north_m: c_nn.max(0.0).sqrt(),
            east_m: c_ee.max(0.0).sqrt(),
            major_m: l1.sqrt(),
            minor_m: l2.sqrt(),
            orientation_deg: orientation,
        }
    }

    /// From a 95 % error radius only: a circle of sigma = radius / 2.4477 (the inverse of
    /// how a circular error's radius is stated).
    pub fn from_error_radius(r95_m: f64) -> Self {
        let s = r95_m / R95_PER_SIGMA;
        Self::from_covariance(s * s, 0.0, s * s)
    }
}

impl Fix {
    /// The uncertainty GST reports: the estimator's, else the radius's.
    pub fn position_sigma(&self) -> PositionSigma {
        self.sigma
            .unwrap_or_else(|| PositionSigma::from_error_radius(self.error_radius_m))
    }

    /// RMC status A: a position whose heading is aligned (Mode >= 2) and whose radius is
    /// not saturated; V otherwise.
    pub fn valid(&self) -> bool {
        self.position.is_some() && self.mode >= 2 && self.error_radius_m < MAX_RADIUS_M
    }

    /// Heading and course mean something once two beacons aligned them.
    fn heading_known(&self) -> bool {
        self.position.is_some() && self.mode >= 2
    }
}

/// GGA's HDOP: a dead-reckoned position has no satellite geometry, so HDOP carries the
/// ErrorRadius divided by this 95 % range error, the UERE gpsd multiplies HDOP by for its
/// `eph` (gpsd 3.22: eph = HDOP x 19 m). gpsd's eph is then ErrorRadius (to 0.02 m);
/// GST carries the standard deviations themselves.
pub const UERE_95_M: f64 = 19.0;

/// DR_STATUS.ErrorRadius saturates here (12 bits x 0.1 m): "unknown, large".
pub const MAX_RADIUS_M: f64 = 409.5;

/// Builds one [`Fix`] per output epoch from the node's output frames (DR_POSITION,
/// DR_STATUS, DR_ACCURACY, stamped alike): the NMEA sentences say exactly what the CAN
/// frames say. An epoch is complete when a frame of another instant comes, or at
/// [`FixAssembler::finish`] (the end of the node's output batch).
#[derive(Debug, Clone, Default)]
pub struct FixAssembler {
    position: Option<(i64, f64, f64)>,
    pending: Option<Fix>,
}

impl FixAssembler {
    pub fn new() -> Self {
        Self::default()
    }

    /// One output frame stamped `t_us`; returns the previous epoch's fix once a frame of a
    /// later epoch shows it is complete.
    pub fn observe(&mut self, t_us: i64, frame: &RawFrame) -> Option<Fix> {
        let msg = decode_frame(frame).ok()?;
        let done = match &self.pending {
            Some(p) if p.t_us != t_us => self.pending.take(),
            _ => None,
        };
        match msg {
            Message::DrPosition(p) => {
                self.position = Some((t_us, p.latitude_deg, p.longitude_deg));
            }
            Message::DrStatus(s) => {
                let position = self
                    .position
                    .take()
                    .filter(|&(t, _, _)| t == t_us)
                    .map(|(_, lat, lon)| (lat, lon));
                self.pending = Some(Fix {
                    t_us,
                    position,
                    heading_deg: s.heading_deg,
                    speed_mps: s.speed_mps,
                    mode: s.mode,
                    error_radius_m: s.error_radius_m,
                    sigma: None,
                });
            }
            Message::DrAccuracy(a) => {
                if let Some(p) = self.pending.as_mut().filter(|p| p.t_us == t_us) {
                    let (se, sn) = (a.sigma_east_m, a.sigma_north_m);
                    p.sigma = Some(PositionSigma::from_covariance(
                        se * se,
                        a.correlation * se * sn,
                        sn * sn,
                    ));
                }
            }
            _ => {}
        }
        done
    }

    /// The epoch still being assembled (call at the end of each output batch).
    pub fn finish(&mut self) -> Option<Fix> {
        self.pending.take()
    }
}

const KNOTS_PER_MPS: f64 = 3600.0 / 1852.0;

/// Formats an epoch's sentences into one reused buffer.
#[derive(Debug, Clone, Default)]
pub struct SentenceWriter {
    buf: String,
}

impl SentenceWriter {
    pub fn new() -> Self {
        Self {
            buf: String::with_capacity(512),
        }
    }

    /// GGA, RMC, VTG, HDT, GST of `fix` (CR LF after each), valid until the next call.
    pub fn epoch(&mut self, fix: &Fix) -> &str {
        self.buf.clear();
        let utc = Utc::of(fix.t_us);
        let known = fix.heading_known();
        // GGA: quality 6 (dead reckoning) with a position, 0 without.
        self.sentence(|b| {
            b.push_str("GPGGA,");
            utc.time(b);
            match fix.position {
                Some((lat, lon)) => {
                    b.push(',');
                    lat_lon(b, lat, lon);
                    b.push_str(",6,00,");
                    num(b, fix.error_radius_m / UERE_95_M, 3);
                    b.push_str(",,M,,M,,");
                }
                None => b.push_str(",,,,,0,00,,,M,,M,,"),
            }
        });
        // RMC: status, mode E (N without a position), date.
        self.sentence(|b| {
            b.push_str("GPRMC,");
            utc.time(b);
            b.push_str(if fix.valid() { ",A," } else { ",V," });
            match fix.position {
                Some((lat, lon)) => lat_lon(b, lat, lon),
                None => b.push_str(",,,"),
            }
            b.push(',');
            if fix.position.is_some() {
                num(b, fix.speed_mps * KNOTS_PER_MPS, 2);
            }
            b.push(',');
            if known {
                num(b, fix.heading_deg, 2);
            }
            b.push(',');
            utc.date(b);
            b.push_str(",,,");
            b.push(if fix.position.is_some() { 'E' } else { 'N' });
        });
        // VTG: course over ground (true), speed in knots and km/h.
        self.sentence(|b| {
            b.push_str("GPVTG,");
            if known {
                num(b, fix.heading_deg, 2);
            }
            b.push_str(",T,,M,");
            if fix.position.is_some() {
                num(b, fix.speed_mps * KNOTS_PER_MPS, 2);
                b.push_str(",N,");
                num(b, fix.speed_mps * 3.6, 2);
                b.push_str(",K,E");
            } else {
                b.push_str(",N,,K,N");
            }
        });
        // HDT: the true heading.
        self.sentence(|b| {
            b.push_str("GPHDT,");
            if known {
                num(b, fix.heading_deg, 2);
            }
            b.push_str(",T");
        });
        // GST: position standard deviations (no pseudorange RMS, no altitude).
        if fix.position.is_some() {
            let s = fix.position_sigma();
            self.sentence(|b| {
                b.push_str("GPGST,");
                utc.time(b);
                b.push_str(",,");
                num(b, s.major_m, 2);
                b.push(',');
                num(b, s.minor_m, 2);
                b.push(',');
                num(b, s.orientation_deg, 1);
                b.push(',');
                num(b, s.north_m, 2);
                b.push(',');
                num(b, s.east_m, 2);
                b.push(',');
            });
        }
        &self.buf
    }

    /// `$` + body + `*HH\r\n`, the checksum over the body.
    fn sentence(&mut self, body: impl FnOnce(&mut String)) {
        self.buf.push('$');
        let start = self.buf.len();
        body(&mut self.buf);
        let cs = checksum(&self.buf.as_bytes()[start..]);
        let _ = write!(self.buf, "*{cs:02X}\r\n");
    }
}

/// XOR of the bytes between `$` and `*`.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |a, b| a ^ b)
}

/// A finite number with `decimals` places (non-finite: empty field).
fn num(b: &mut String, v: f64, decimals: usize) {
    if v.is_finite() {
        let _ = write!(b, "{v:.decimals$}");
    }
}

/// `ddmm.mmmmmm,N,dddmm.mmmmmm,E` (6 decimals of minutes: 2 mm), rounded once in integers
/// so that 59.9999999' never prints as 60'.
fn lat_lon(b: &mut String, lat: f64, lon: f64) {
    angle(b, lat, 2);
    b.push_str(if lat < 0.0 { ",S," } else { ",N," });
    angle(b, lon, 3);
    b.push(',');
    b.push(if lon < 0.0 { 'W' } else { 'E' });
}

fn angle(b: &mut String, deg: f64, width: usize) {
    const MICRO_MIN_PER_DEG: f64 = 60.0 * 1e6;
    let um = (deg.abs() * MICRO_MIN_PER_DEG).round() as u64;
    let d = um / 60_000_000;
    let m = um % 60_000_000;
    if deg.is_finite() {
        let _ = write!(b, "{d:0width$}{:02}.{:06}", m / 1_000_000, m % 1_000_000);
    }
}

/// A UTC instant broken down (proleptic Gregorian, from Unix microseconds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Utc {
    pub year: i64,
    pub month: u32,
    pub day: u32,
    pub hour: u32,
    pub minute: u32,
    pub second: u32,
    /// Hundredths of a second (truncated, as receivers do).
    pub centi: u32,
}

impl Utc {
    pub fn of(t_us: i64) -> Self {
        let secs = t_us.div_euclid(1_000_000);
        let centi = (t_us.rem_euclid(1_000_000) / 10_000) as u32;
        let days = secs.div_euclid(86_400);
        let sod = secs.rem_euclid(86_400) as u32;
        // Howard Hinnant's civil_from_days.
        let z = days + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
        let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
        let year = yoe + era * 400 + i64::from(month <= 2);
        Self {
            year,
            month,
            day,
            hour: sod / 3600,
            minute: sod / 60 % 60,
            second: sod % 60,
            centi,
        }
    }

    fn time(&self, b: &mut String) {
        let _ = write!(
            b,
            "{:02}{:02}{:02}.{:02}",
            self.hour, self.minute, self.second, self.centi
        );
    }

    fn date(&self, b: &mut String) {
        let _ = write!(
            b,
            "{:02}{:02}{:02}",
            self.day,
            self.month,
            self.year.rem_euclid(100)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix() -> Fix {
        Fix {
            t_us: 1_700_000_123_456_789,
            position: Some((35.681_236_7, 139.767_125_3)),
            heading_deg: 91.25,
            speed_mps: 10.0,
            mode: 3,
            error_radius_m: 2.4477,
            sigma: None,
        }
    }

    fn sentences(s: &str) -> Vec<&str> {
        s.split("\r\n").filter(|l| !l.is_empty()).collect()
    }

    #[test]
    fn every_sentence_has_a_correct_checksum_and_crlf() {
        let mut w = SentenceWriter::new();
        for f in [
            fix(),
            Fix {
                position: None,
                mode: 0,
                ..fix()
            },
        ] {
            let text = w.epoch(&f).to_string();
            assert!(text.ends_with("\r\n"));
            for l in sentences(&text) {
                let (body, cs) = l[1..].split_once('*').expect("a checksum");
                assert_eq!(
                    u8::from_str_radix(cs, 16).unwrap(),
                    checksum(body.as_bytes()),
                    "{l}"
                );
                assert!(
                    l.len() <= 82,
                    "NMEA 0183 caps a sentence at 82 characters: {l}"
                );
            }
        }
    }

    #[test]
    fn a_dead_reckoned_epoch_reads_as_u_blox_flags_it() {
        let mut w = SentenceWriter::new();
        let text = w.epoch(&fix()).to_string();
        let s = sentences(&text);
        let strip = |l: &str| l[..l.find('*').unwrap()].to_string();
        // 2023-11-14 22:15:23.45 UTC
        assert_eq!(
            strip(s[0]),
            "$GPGGA,221523.45,3540.874202,N,13946.027518,E,6,00,0.129,,M,,M,,"
        );
        assert_eq!(
            strip(s[1]),
            "$GPRMC,221523.45,A,3540.874202,N,13946.027518,E,19.44,91.25,141123,,,E"
        );
        assert_eq!(strip(s[2]), "$GPVTG,91.25,T,,M,19.44,N,36.00,K,E");
        assert_eq!(strip(s[3]), "$GPHDT,91.25,T");
        assert_eq!(strip(s[4]), "$GPGST,221523.45,,1.00,1.00,0.0,1.00,1.00,");
    }

    #[test]
    fn before_the_first_fix_quality_0_and_no_position() {
        let mut w = SentenceWriter::new();
        let f = Fix {
            position: None,
            mode: 0,
            error_radius_m: MAX_RADIUS_M,
            ..fix()
        };
        let text = w.epoch(&f).to_string();
        let s = sentences(&text);
        assert!(s[0].starts_with("$GPGGA,221523.45,,,,,0,"), "{}", s[0]);
        assert!(
            s[1].starts_with("$GPRMC,221523.45,V,,,,,,,141123,,,N*"),
            "{}",
            s[1]
        );
        assert!(s[3].starts_with("$GPHDT,,T*"), "{}", s[3]);
        assert_eq!(s.len(), 4, "no GST without a position");
    }

    #[test]
    fn one_beacon_only_is_flagged_v_with_mode_e_and_no_heading() {
        let mut w = SentenceWriter::new();
        let f = Fix { mode: 1, ..fix() };
        let text = w.epoch(&f).to_string();
        let s = sentences(&text);
        assert!(s[0].contains(",6,00,"));
        assert!(
            s[1].starts_with("$GPRMC,221523.45,V,3540.874202,N,"),
            "{}",
            s[1]
        );
        assert!(s[1].contains(",19.44,,141123,,,E*"), "{}", s[1]);
        assert!(s[3].starts_with("$GPHDT,,T*"));
    }

    #[test]
    fn southern_western_and_edge_angles() {
        let mut b = String::new();
        lat_lon(&mut b, -33.999_999_999, -0.5);
        assert_eq!(b, "3400.000000,S,00030.000000,W");
    }

    #[test]
    fn utc_dates_cross_leap_years_and_the_epoch() {
        let u = Utc::of(0);
        assert_eq!((u.year, u.month, u.day, u.hour), (1970, 1, 1, 0));
        let u = Utc::of(951_782_400_000_000); // 2000-02-29
        assert_eq!((u.year, u.month, u.day), (2000, 2, 29));
        let u = Utc::of(-1); // 1969-12-31 23:59:59.99
        assert_eq!(
            (u.year, u.month, u.day, u.hour, u.minute, u.second, u.centi),
            (1969, 12, 31, 23, 59, 59, 99)
        );
    }

    #[test]
    fn an_epoch_is_assembled_from_position_status_and_accuracy() {
        use crate::frames::{DrAccuracy, DrPosition, DrStatus, Encoder};
        let mut enc = Encoder::new();
        let mut a = FixAssembler::new();
        let t = 1_700_000_000_100_000;
        let status = DrStatus {
            heading_deg: 10.0,
            speed_mps: 5.0,
            error_radius_m: 4.9,
            mode: 2,
            stopped: false,
            zero_point_valid: true,
            sensitivity_valid: false,
            corrected: false,
        };
        let frames = [
            enc.encode(&Message::DrPosition(DrPosition {
                latitude_deg: 34.7,
                longitude_deg: 137.7,
            })),
            enc.encode(&Message::DrStatus(status)),
            enc.encode(&Message::DrAccuracy(DrAccuracy {
                sigma_east_m: 2.0,
                sigma_north_m: 1.0,
                correlation: 0.0,
                heading_sigma_deg: 0.5,
            })),
        ];
        for f in &frames {
            assert!(a.observe(t, f).is_none(), "the epoch is not complete yet");
        }
        // the next epoch's first frame completes it
        let fix = a.observe(t + 100_000, &frames[0]).expect("complete");
        assert_eq!(
            fix.position.map(|p| (p.0 * 1e7).round()),
            Some(347_000_000.0)
        );
        let s = fix.position_sigma();
        assert!(
            (s.east_m - 2.0).abs() < 1e-9 && (s.north_m - 1.0).abs() < 1e-9,
            "{s:?}"
        );
        assert!((s.orientation_deg - 90.0).abs() < 1e-9);
        // without DR_ACCURACY: from the radius, at the end of the batch
        a.observe(t + 100_000, &frames[1]);
        let fix = a.finish().expect("finished by the batch end");
        assert!(fix.sigma.is_none());
        assert!((fix.position_sigma().east_m - 4.9 / R95_PER_SIGMA).abs() < 1e-3);
    }

    #[test]
    fn the_covariance_ellipse_is_oriented_from_north() {
        // longer east-west: major axis at 90 deg
        let s = PositionSigma::from_covariance(4.0, 0.0, 1.0);
        assert!((s.major_m - 2.0).abs() < 1e-12 && (s.minor_m - 1.0).abs() < 1e-12);
        assert!((s.orientation_deg - 90.0).abs() < 1e-9, "{s:?}");
        // 45 deg (north-east)
        let s = PositionSigma::from_covariance(2.0, 1.0, 2.0);
        assert!((s.orientation_deg - 45.0).abs() < 1e-9, "{s:?}");
        let s = PositionSigma::from_error_radius(2.0 * R95_PER_SIGMA);
        assert!((s.north_m - 2.0).abs() < 1e-12 && (s.east_m - 2.0).abs() < 1e-12);
    }
}
