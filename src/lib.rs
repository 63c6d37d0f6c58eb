//! beacon-dr: a CAN-bus gateway that keeps a car's position without GPS.
//!
//! It reads speed-pulse, yaw-gyro and infrared roadside-beacon frames, runs a
//! dead-reckoning engine that is recalibrated at every stop and reset at every
//! beacon, and re-broadcasts position frames. See `ARCHITECTURE.md` for the map.
//!
//! The sans-IO core (frames, candump, odometer, vehicle, engine, node, geo, config) is the crate
//! `beacon-dr-core`, re-exported here. Layers, from the wire inwards:
//! - [`frames`]: the DBC messages, alive counter, CRC and validation.
//! - [`candump`]: streaming read/write of `candump -l` logs.
//! - [`bus`]: which interface carries what (vehicle, beacon, output) and the kernel filters.
//! - [`node`]: the sans-IO gateway core: raw frames and time in, frames out.
//! - [`engine`]: the dead-reckoning estimator (pure, deterministic, layout-free inputs).
//! - [`geo`]: WGS84 <-> local east/north plane.
//! - [`odometer`]: free-running distance counters -> increments (wrap, gaps, jumps).
//! - [`vehicle`]: a car's own frames through its DBC: the vehicle-bus mapping.
//! - [`sim`]: routes, sensor models and the paper's scenarios.
//! - [`analysis`]: evaluation against truth, the beacon spacing planner, plots.
//! - [`gateway`]: the live tokio service on SocketCAN and persistence.
//! - [`outfile`]: output files that never harm the inputs (atomic, same-file refusal).

pub use beacon_dr_core::{
    bus, candump, config, engine, frames, geo, nmea, node, odometer, vehicle,
};

#[cfg(feature = "tools")]
pub mod analysis;
pub mod gateway;
pub mod outfile;
#[cfg(feature = "tools")]
pub mod sim;
