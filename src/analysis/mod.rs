//! Evaluation against truth, the beacon spacing planner, plots. OWNER: analysis helper.
//!
//! - [`evaluate`]: scores a replayed drive against the simulator's truth (`beacon-dr evaluate`).
//! - [`spacing`]: the beacon spacing planner of the paper's sec. 4.4 (`beacon-dr plan-spacing`).
//! - [`spacing_mc`]: the Monte Carlo check of the planner with the simulator and engine.
//! - [`demo`], [`sweep`]: the paper's experiments, on their own seeds and over many.
//! - [`plot`], [`geojson`]: seeing a drive and the spacing curve.
//! - [`truth`]: readers for the simulator's `truth.csv` and `beacons.csv`.
//! - [`vehicle_check`]: `beacon-dr vehicle check`, a vehicle mapping on a recorded log.
pub mod demo;
pub mod evaluate;
pub mod geojson;
pub mod plot;
pub mod spacing;
pub mod spacing_mc;
pub mod stats;
pub mod sweep;
pub mod truth;
pub mod vehicle_check;
