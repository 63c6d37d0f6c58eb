//! The sans-IO gateway core: decoded frames and time in, output frames out.
//! OWNER: lead. API (fixed; bodies being written):
//!
//! ```ignore
//! let mut node = Node::new(&config);
//! node.handle_frame(t_us, &raw, &mut out);   // out: Vec<(i64, RawFrame)>
//! node.poll(t_us, &mut out);                 // live timer: outputs due by t_us
//! node.next_deadline();                      // Option<i64>: when the next output is due
//! node.stats();                              // NodeStats
//! node.persisted_state() / node.restore(state, t_us)
//! ```
use crate::config::Config;
use crate::frames::RawFrame;

/// Counters of everything the node received, rejected and sent.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct NodeStats {
    /// Frames offered to the node, by outcome.
    pub received: u64,
    pub accepted: u64,
    pub unknown_id: u64,
    pub crc_errors: u64,
    pub dlc_errors: u64,
    pub range_errors: u64,
    pub counter_gaps: u64,
    pub lost_frames: u64,
    /// Accepted input frames per input message (speed, gyro, info, passage).
    pub accepted_by_input: [u64; 4],
    pub unusable_passages: u64,
    pub rejected_fixes: u64,
    pub fixes: u64,
    pub time_warnings: u64,
    pub sent: u64,
    pub tx_dropped: u64,
}

/// What survives a restart (serialised by the gateway's persistence).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PersistedState {
    pub zero_point_mv: f64,
    pub zero_point_valid: bool,
    /// (temperature degC, zero point mV) pairs measured at stops.
    pub temperature_zero_points: Vec<(f64, f64)>,
    pub sensitivity_mv_per_dps: f64,
    pub sensitivity_valid: bool,
    pub distance_per_pulse_m: f64,
    /// Last position (WGS84), heading, mode and error radius; None when no position was known.
    pub position: Option<PersistedPosition>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PersistedPosition {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub origin_latitude_deg: f64,
    pub origin_longitude_deg: f64,
    pub heading_deg: f64,
    pub mode: u8,
    pub error_radius_m: f64,
    /// Cumulative pulse counter at save time: if the first pulse frame after restart shows
    /// another count, the car moved while we were off.
    pub pulse_count: Option<u16>,
}

pub struct Node {
    _config: Config,
}

impl Node {
    pub fn new(config: &Config) -> Self {
        Self {
            _config: config.clone(),
        }
    }
    pub fn handle_frame(&mut self, _t_us: i64, _frame: &RawFrame, _out: &mut Vec<(i64, RawFrame)>) {}
    pub fn poll(&mut self, _t_us: i64, _out: &mut Vec<(i64, RawFrame)>) {}
    pub fn next_deadline(&self) -> Option<i64> {
        None
    }
    pub fn stats(&self) -> NodeStats {
        NodeStats::default()
    }
    /// A frame the socket could not send (ENOBUFS, bus-off): counted in the stats.
    pub fn note_tx_dropped(&mut self) {}
    pub fn persisted_state(&self) -> PersistedState {
        PersistedState::default()
    }
    pub fn restore(&mut self, _state: PersistedState) {}
}
