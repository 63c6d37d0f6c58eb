//! Evaluation against truth, the beacon spacing planner, plots. OWNER: analysis helper.
pub mod demo;
pub mod evaluate;
pub mod spacing;
