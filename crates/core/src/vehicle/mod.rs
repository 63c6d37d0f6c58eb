//! A car's own frames, read through the car's DBC (issue 9).
//!
//! - [`dbc`]: the DBC file at run time, tolerant of published files' quirks; finds the
//!   messages and signals a mapping names and reports what is missing with file and line.
//! - [`field`]: a signal's bits, precomputed (Intel and Motorola in one shift and mask).
//! - [`lines`]: the `SG_`, `SG_MUL_VAL_` and `VAL_` statements, parsed one line at a time.
//! - [`config`]: `[vehicle_bus]` and `[beacon_bus]` of the configuration.
//! - [`mapping`]: the compiled mapping: CAN id -> plan; frames -> yaw rate (deg/s) and
//!   distance (m) for the engine.
//!
//! Pure: no I/O but reading the DBC file in [`mapping::VehicleMapping::load`], no clock.
pub mod config;
pub mod dbc;
pub mod field;
pub mod lines;
pub mod mapping;

pub use config::{BeaconBusConfig, VehicleBusConfig};
pub use dbc::{DbcError, DbcFile, DbcSignal, MessageRef};
pub use mapping::{Mapped, MappingError, Outcome, VehicleMapping, VehicleStats};
