//! The live service on SocketCAN, replay, persistence. OWNER: gateway helper (replay: lead).
//!
//! - [`live`]: the service loop (`beacon-dr run`): interfaces <-> [`crate::node::Node`],
//!   time; driven by its caller (bus backend, wall clock, shutdown future).
//! - [`port`]: the two traits the loop needs of a bus (open, recv, send) and error classes.
//! - [`socket`]: SocketCAN open/filters/stamps, non-blocking send, error classes, backoff.
//! - [`membus`]: an in-memory bus for host tests of the loop (no kernel CAN needed).
//! - [`nmea_server`]: `[nmea] listen`: the NMEA 0183 sentences over TCP.
//! - [`clock`]: kernel receive stamps -> a monotonic engine clock.
//! - [`persist`]: the state file (atomic save, checked load, corrupt files set aside).
//! - [`notify`]: systemd readiness and watchdog.
//! - [`diag`]: the exit summary and rate-limited rejected-frame warnings.
//! - [`replay`]: `beacon-dr replay` (the same node, driven by a log).
pub mod clock;
pub mod diag;
pub mod live;
pub mod membus;
pub mod nmea_server;
pub mod notify;
pub mod persist;
pub mod port;
pub mod replay;
pub mod socket;

use crate::config::{Config, ConfigError};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// `beacon-dr run --can IFACE [--config FILE] [--state-dir DIR]`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Exit status: 0 after SIGTERM or SIGINT (the state saved); on a permanent error, after a message saying what to do: 68 not a CAN interface, 69 no CAN support in the kernel (`modprobe can can_raw`), 77 permission denied (the unit does not restart on these); 1 another error (the configuration, the DBC). An interface that does not exist yet is waited for."
)]
pub struct RunArgs {
    /// SocketCAN interface to serve (e.g. can0, vcan0); where the configuration names its
    /// vehicle, beacon and output interfaces, only the buses it leaves out.
    #[arg(long, value_name = "IFACE", value_parser = parse_interface_name)]
    pub can: String,
    /// Configuration file (TOML); without it the built-in defaults are used.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Where the state is kept; overrides `[gateway] state_dir` of the configuration.
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    /// Serve an empty in-memory bus instead of SocketCAN (the interface never appears):
    /// for tests of the binary's start, signals, state and summary on hosts without CAN.
    #[arg(long, hide = true)]
    pub test_bus: bool,
}

impl RunArgs {
    /// Wire the live loop to SocketCAN, the system clock and SIGTERM/SIGINT. A permanent
    /// error (no CAN support, not a CAN interface, permission) exits the process with its
    /// code ([`live::Fatal::exit_code`]) after the loop has logged what to do.
    pub fn run(self) -> anyhow::Result<()> {
        let ServiceConfig {
            core: config,
            gateway: gw,
            nmea,
        } = ServiceConfig::load_with(self.config.as_deref(), self.state_dir.as_deref())?;
        check_state_dir(&gw.state_dir)?;
        // the car's DBC is read once, at the start; a mapping that cannot be built is fatal
        let vehicle = match &config.vehicle_bus {
            Some(v) => Some(
                crate::vehicle::VehicleMapping::load(v, self.config.as_deref())
                    .context("building the [vehicle_bus] mapping")?,
            ),
            None => None,
        };
        // `--can` serves the one bus of a configuration that names none; the configured
        // vehicle, beacon and output interfaces otherwise
        let plan = live::InterfacePlan::from_config(
            &config,
            &self.can,
            vehicle.as_ref(),
            gw.receive_all_ids,
        )
        .map_err(anyhow::Error::msg)?;
        if let Some(m) = &vehicle
            && !self.test_bus
        {
            let bytes = m.largest_frame();
            if let Some(why) = socket::fd_mode_missing(m.interface(), bytes) {
                tracing::warn!("{why}");
            }
        }
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .context("building the tokio runtime")?;
        let result = runtime.block_on(async {
            // Handlers first: a SIGTERM during the restore must still be a clean shutdown.
            let shutdown = shutdown_signal().context("installing the signal handlers")?;
            let nmea = nmea_server::NmeaServer::bind(&nmea)
                .await
                .with_context(|| format!("[nmea] listen = {:?}", nmea.listen))?;
            let setup = live::LiveSetup {
                plan,
                gateway: gw,
                config,
                vehicle,
                nmea,
            };
            let wall = port::SystemWallClock;
            anyhow::Ok(if self.test_bus {
                live::run(membus::MemBus::new(), wall, setup, shutdown).await
            } else {
                live::run(socket::SocketCan, wall, setup, shutdown).await
            })
        })?;
        drop(runtime);
        match result {
            Ok(_) => Ok(()),
            Err(fatal) => std::process::exit(fatal.exit_code()),
        }
    }
}

/// The state directory must be one: an empty name or a file there would leave the
/// service running without ever saving its calibration (it warned once and went on). A
/// missing directory is created at the first save.
fn check_state_dir(dir: &std::path::Path) -> anyhow::Result<()> {
    // (an empty name is the configuration's check, `ServiceConfig`)
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => anyhow::bail!(
            "state directory {} ([gateway] state_dir or --state-dir) is not a directory",
            dir.display()
        ),
        _ => {}
    }
    if dir.is_relative() {
        tracing::warn!(
            "state directory {} is relative: it is {} from this working directory (a service manager may start elsewhere)",
            dir.display(),
            std::env::current_dir()
                .map(|c| c.join(dir).display().to_string())
                .unwrap_or_else(|_| "unknown".into())
        );
    }
    Ok(())
}

/// Completes at the first SIGTERM or SIGINT (the handlers are installed at once).
pub fn shutdown_signal() -> std::io::Result<impl std::future::Future<Output = ()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut sigterm = signal(SignalKind::terminate())?;
    let mut sigint = signal(SignalKind::interrupt())?;
    Ok(async move {
        tokio::select! {
            _ = sigterm.recv() => tracing::info!("SIGTERM: saving state and exiting"),
            _ = sigint.recv() => tracing::info!("SIGINT: saving state and exiting"),
        }
    })
}

/// A Linux network interface name: 1..=15 bytes, no '/', no whitespace, not "." or "..".
pub fn parse_interface_name(s: &str) -> Result<String, String> {
    let bad = s.is_empty()
        || s.len() >= libc::IFNAMSIZ
        || s == "."
        || s == ".."
        || s.chars().any(|c| c == '/' || c == ':' || c.is_whitespace());
    if bad {
        Err(format!(
            "not a network interface name: {s:?} (1..15 characters, no '/', ':' or spaces)"
        ))
    } else {
        Ok(s.to_string())
    }
}

/// The configuration file as the service reads it: the core's sections (engine, outputs)
/// and the service's own `[gateway]` section, parsed from the same text. The core lets
/// `[gateway]` through unread, so that the core knows nothing of the service.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServiceConfig {
    pub core: Config,
    pub gateway: GatewayConfig,
    /// `[nmea]`: the NMEA 0183 TCP server (off by default).
    pub nmea: nmea_server::NmeaConfig,
}

impl ServiceConfig {
    pub fn from_toml_str(text: &str, path: &str) -> Result<Self, ConfigError> {
        Self::from_toml_str_with(text, path, None)
    }

    /// As [`Self::from_toml_str`], with `run --state-dir` in place of `[gateway]
    /// state_dir` (checked instead of it).
    pub fn from_toml_str_with(
        text: &str,
        path: &str,
        state_dir: Option<&Path>,
    ) -> Result<Self, ConfigError> {
        /// The service's sections; the core's are checked by `Config`.
        #[derive(serde::Deserialize)]
        struct Sections {
            #[serde(default)]
            gateway: GatewayConfig,
            #[serde(default)]
            nmea: nmea_server::NmeaConfig,
        }
        let core = Config::from_toml_str_unchecked(text, path)?;
        let mut s: Sections = toml::from_str(text).map_err(|e| {
            ConfigError::toml(text, path, &e, &|k| {
                crate::config::whole_numbers_in(GATEWAY_CHECKS, k)
                    .or_else(|| crate::config::whole_numbers_in(nmea_server::NMEA_CHECKS, k))
            })
        })?;
        if let Some(dir) = state_dir {
            s.gateway.state_dir = dir.to_path_buf();
        }
        // every problem of both at once
        let mut problems = core.validate().err().unwrap_or_default();
        problems.extend(crate::config::problems(&s.gateway, GATEWAY_CHECKS, &[]));
        if s.gateway.state_dir.as_os_str().is_empty() {
            // `run` refuses it (`check_state_dir`): so does every command
            problems.push(crate::config::Problem {
                key: "[gateway] state_dir".into(),
                value: "\"\"".into(),
                allowed: "a directory name (where the calibration is kept)".into(),
            });
        }
        problems.extend(s.nmea.problems());
        if !problems.is_empty() {
            return Err(ConfigError::invalid(text, path, problems));
        }
        Ok(Self {
            core,
            gateway: s.gateway,
            nmea: s.nmea,
        })
    }

    /// Load `path` if given, else the defaults.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        Self::load_with(path, None)
    }

    /// Load `path` (or the defaults) with `run --state-dir` in place of the file's.
    pub fn load_with(path: Option<&Path>, state_dir: Option<&Path>) -> Result<Self, ConfigError> {
        let Some(path) = path else {
            let mut d = Self::default();
            if let Some(dir) = state_dir {
                d.gateway.state_dir = dir.to_path_buf();
            }
            return Ok(d);
        };
        let text = crate::config::read_config_text(path)?;
        Self::from_toml_str_with(&text, &path.display().to_string(), state_dir)
    }
}

/// The engine's configuration of `--config FILE` (defaults without it), the whole file
/// checked as `run` checks it: the service's `[gateway]` and `[nmea]` too, so that a
/// command never accepts a file the service would refuse. Every command that takes
/// `--config` reads it through this.
pub fn load_config(path: Option<&Path>) -> Result<Config, ConfigError> {
    ServiceConfig::load(path).map(|s| s.core)
}

/// The ranges of the `[gateway]` keys (see [`crate::config::CHECKS`] for the core's).
pub const GATEWAY_CHECKS: &[crate::config::Check<GatewayConfig>] = {
    use crate::config::Range;
    use beacon_dr_core::config_check as check;
    &[
        // the service's timers (a week at most: a timer far in the future overflows)
        check!([gateway] persist_interval_s, Range::from(0.0).to(7.0 * 86_400.0)),
        check!([gateway] reject_log_interval_s, Range::from(0.0).to(7.0 * 86_400.0)),
        check!([gateway] output_delay_ms, Range::from(0.0).to(10_000.0)),
    ]
};

/// `[gateway]` section of the configuration: settings of the live service.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GatewayConfig {
    /// Where calibration and the last position are kept across restarts.
    pub state_dir: std::path::PathBuf,
    /// How often the state is written while running (seconds); 0: only at shutdown.
    pub persist_interval_s: u64,
    /// At most one rejected-frame warning (counts by kind) per this many seconds;
    /// 0: none (the counts stay in the exit summary and in DR_DIAG on the bus).
    pub reject_log_interval_s: u64,
    /// Receive every frame instead of kernel-filtering the four input IDs, so that frames
    /// of unknown IDs reach the node and are counted (`unknown_id`). Costs CPU on a busy
    /// bus; for diagnostics and tests.
    pub receive_all_ids: bool,
    /// Outputs due at T are written by the first frame stamped after T (before it is
    /// applied, exactly as replay does), so they hold every frame stamped up to T even if
    /// the kernel delivered some late. If no such frame comes (a silent bus), a timer
    /// writes them this long after T, computed as of T. Outputs after a fix: at once.
    pub output_delay_ms: u32,
}
impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            state_dir: "/var/lib/beacon-dr".into(),
            persist_interval_s: 30,
            reject_log_interval_s: 10,
            receive_all_ids: false,
            output_delay_ms: 100,
        }
    }
}
