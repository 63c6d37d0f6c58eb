//! Scenario simulator: routes, sensor models, scenarios. OWNER: sim helper.
pub mod cli;
