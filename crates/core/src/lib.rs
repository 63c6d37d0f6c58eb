//! beacon-dr's sans-IO core: everything between the socket and the socket.
//!
//! Time and frames go in, frames come out; nothing here reads a clock, touches a file or a
//! socket, or depends on an async runtime (the crate boundary makes that the compiler's
//! rule: see `Cargo.toml`). The `beacon-dr` crate wraps it in the live service, replay and
//! the tools. Layers, from the wire inwards:
//! - [`frames`]: the DBC messages of the bus contract, alive counter, CRC and validation.
//! - [`candump`]: streaming read/write of `candump -l` logs.
//! - [`bus`]: which interface carries what (vehicle, beacon, output) and the kernel filters.
//! - [`odometer`]: free-running odometer counters (wrap, lost and late frames, jumps).
//! - [`vehicle`]: a car's own frames through its DBC (runtime DBC, the compiled mapping).
//! - [`node`]: the gateway core: raw frames and time in, output frames out.
//! - [`engine`]: the dead-reckoning estimator (pure, deterministic, physical-unit inputs).
//! - [`geo`]: WGS84 <-> local east/north plane.
//! - [`config`]: the configuration of all of the above (TOML).

pub mod bus;
pub mod candump;
pub mod config;
pub mod engine;
pub mod frames;
pub mod geo;
pub mod nmea;
pub mod node;
pub mod odometer;
pub mod vehicle;
