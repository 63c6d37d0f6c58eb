//! The live service on SocketCAN, replay, persistence. OWNER: gateway helper (replay: lead).
pub mod replay;
#[derive(clap::Args)]
pub struct RunArgs {}
impl RunArgs {
    pub fn run(self) -> anyhow::Result<()> {
        anyhow::bail!("not yet built")
    }
}

/// `[gateway]` section of the configuration: settings of the live service.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GatewayConfig {
    /// Where calibration and the last position are kept across restarts.
    pub state_dir: std::path::PathBuf,
    /// How often the state is written while running (seconds).
    pub persist_interval_s: u64,
}
impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            state_dir: "/var/lib/beacon-dr".into(),
            persist_interval_s: 30,
        }
    }
}
