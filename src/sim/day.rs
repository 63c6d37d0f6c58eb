//! A drive of any length, streamed: the soak tests' input (`cargo bench --bench soak`, the
//! live loop's 10^6-frame memory test). One closed chunk (stop, then laps of a 1.8 km city
//! loop with beacons A and B and three signal stops per lap, back at the start pose) is
//! simulated once; [`DayDrive`] yields it again and again, each repetition shifted in time,
//! its pulse counter continued and every frame re-encoded (alive counters and CRCs run on),
//! so the node sees one continuous drive while the generator holds one chunk (~30 min),
//! whatever the length.
use super::route::{Pose, RouteBuilder};
use super::scenarios::{BEACON_A, BEACON_B, ORIGIN, Scenario};
use super::sensors::SensorConfig;
use crate::candump::LogFrame;
use crate::frames::{Encoder, Message, decode_frame};

const CITY_LOOP: [(f64, f64); 8] = [
    (200.0, 0.0),
    (200.0, -150.0),
    (450.0, -150.0),
    (450.0, 100.0),
    (300.0, 100.0),
    (300.0, 250.0),
    (-100.0, 250.0),
    (-100.0, 0.0),
];
const CITY_RADII: [f64; 8] = [15.0, 15.0, 15.0, 15.0, 15.0, 15.0, 60.0, 15.0];
/// Signal stops per lap: (route coordinate in the lap, seconds).
const LAP_STOPS: [(f64, f64); 3] = [(150.0, 25.0), (800.0, 40.0), (1400.0, 30.0)];
const LAP_M: f64 = 1800.0;

/// The chunk: `laps` laps from a 30 s stop, ending where it began (same pose, standing).
pub fn chunk_scenario(laps: usize) -> Scenario {
    let mut b = RouteBuilder::new(Pose::new(0.0, 0.0, 60.0))
        .speed_kmh(40.0)
        .stop(30.0);
    for lap in 0..laps {
        let s0 = b.s();
        b = b
            .closed_loop(&CITY_LOOP, &CITY_RADII, Some(LAP_M))
            .beacon_at(BEACON_A, s0 + 100.0)
            .beacon_at(BEACON_B, s0 + 400.0);
        for &(at, dur) in &LAP_STOPS {
            b = b.insert_stop(s0 + at, dur + (lap % 3) as f64 * 5.0);
        }
    }
    let route = b.stop(30.0).build().expect("the day chunk's route builds");
    Scenario {
        name: "day-chunk",
        description: "laps of a 1.8 km city loop (beacons A, B; three signal stops a lap), closed",
        default_seed: 2400,
        origin: ORIGIN,
        route,
        sensors: SensorConfig::default(),
        faults: Default::default(),
    }
}

/// What a [`DayDrive`] holds per chunk (for the soak report).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChunkInfo {
    pub frames: usize,
    pub duration_s: f64,
    pub stops: usize,
    pub passages: usize,
}

/// The chunk repeated until `duration_s` of drive, frame by frame.
pub struct DayDrive {
    chunk: Vec<LogFrame>,
    period_us: i64,
    pulse_step: u16,
    end_us: i64,
    rep: i64,
    i: usize,
    encoder: Encoder,
    info: ChunkInfo,
}

impl DayDrive {
    /// `hours` of drive from chunks of `laps` laps (8 laps: ~37 min, ~330,000 frames).
    pub fn new(hours: f64, laps: usize, seed: u64) -> Self {
        let sc = chunk_scenario(laps);
        let run = super::simulate(&sc, seed);
        let first = run.frames.first().map_or(0, |f| f.t_us);
        let last = run.frames.last().map_or(0, |f| f.t_us);
        // one speed period past the last frame, so the grid of every sensor continues
        let period_us = last - first + 20_000;
        let pulses = |f: &LogFrame| match decode_frame(&f.frame) {
            Ok(Message::VehicleSpeedPulse(p)) => Some(p.pulse_count),
            _ => None,
        };
        let p0 = run.frames.iter().find_map(pulses).unwrap_or(0);
        let p1 = run.frames.iter().rev().find_map(pulses).unwrap_or(0);
        let info = ChunkInfo {
            frames: run.frames.len(),
            duration_s: period_us as f64 * 1e-6,
            stops: run.stops.len(),
            passages: run.passages.len(),
        };
        Self {
            chunk: run.frames,
            period_us,
            pulse_step: p1.wrapping_sub(p0),
            end_us: first + (hours * 3600e6) as i64,
            rep: 0,
            i: 0,
            encoder: Encoder::new(),
            info,
        }
    }

    pub fn chunk_info(&self) -> ChunkInfo {
        self.info
    }
}

impl Iterator for DayDrive {
    type Item = LogFrame;

    fn next(&mut self) -> Option<LogFrame> {
        if self.chunk.is_empty() {
            return None;
        }
        if self.i == self.chunk.len() {
            self.i = 0;
            self.rep += 1;
        }
        let f = self.chunk[self.i];
        self.i += 1;
        let t_us = f.t_us + self.rep * self.period_us;
        if t_us >= self.end_us {
            return None;
        }
        let mut msg = decode_frame(&f.frame).ok()?;
        if let Message::VehicleSpeedPulse(p) = &mut msg {
            let k = (self.rep as u64 % 65_536) as u16;
            p.pulse_count = p.pulse_count.wrapping_add(self.pulse_step.wrapping_mul(k));
        }
        Some(LogFrame::new(t_us, self.encoder.encode(&msg)))
    }
}
