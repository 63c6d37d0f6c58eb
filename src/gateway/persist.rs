//! State that survives restarts and power loss: `<state_dir>/state.json`.
//!
//! The file is a small JSON envelope around the node's [`PersistedState`]:
//!
//! ```json
//! {"format":"beacon-dr-state","version":1,"saved_unix_ms":1765590000000,
//!  "crc32":"1c291ca3","state":"{\"zero_point_mv\":2501.2,...}"}
//! ```
//!
//! `state` is the `PersistedState` as JSON *text* (a string), so that the CRC-32
//! (ISO-HDLC, the zlib/PNG one) covers exactly the bytes that were written; read it with
//! `jq -r .state state.json | jq .`.
//!
//! Why it never fails to load after `kill -9` or a power cut: a save writes a temp file
//! in the same directory, fsyncs it, renames it over `state.json` (atomic on POSIX) and
//! fsyncs the directory, so `state.json` is always either the old or the new complete
//! file. A save also decodes what it is about to write and refuses to write a file that
//! would not load (e.g. a NaN, which JSON cannot carry).
//!
//! At start a file that is not JSON, not ours, of another format version, or whose
//! checksum does not match is reported and renamed to `state.json.corrupt-<unix seconds>`;
//! the service then starts with the configured (nominal) calibration. Never fatal.
use crate::node::PersistedState;
use serde::{Deserialize, Serialize};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// File name inside the state directory.
pub const STATE_FILE: &str = "state.json";
/// The envelope's `format` tag: a JSON file without it is someone else's.
pub const FORMAT: &str = "beacon-dr-state";
/// Bumped when `PersistedState` changes incompatibly; other versions are set aside.
pub const VERSION: u32 = 1;
/// Prefix of the temp files a save writes before the rename.
const TEMP_PREFIX: &str = ".state.json.tmp-";

const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Envelope {
    format: String,
    version: u32,
    saved_unix_ms: u64,
    /// CRC-32 of `state`'s bytes, 8 lower-case hex digits.
    crc32: String,
    /// `PersistedState` as JSON text.
    state: String,
}

/// I/O failures of the state directory (the service logs them and goes on).
#[derive(Debug, thiserror::Error)]
pub enum PersistError {
    #[error("cannot write state file {path}: {source}")]
    Write { path: PathBuf, source: io::Error },
    #[error("cannot read state file {path}: {source}")]
    Read { path: PathBuf, source: io::Error },
    #[error("state not written, it would not load back: {0}")]
    NotRoundTrip(Rejected),
}

/// Why a state file was not used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejected {
    #[error("not JSON: {0}")]
    NotJson(String),
    #[error("not a beacon-dr state file (no \"format\": \"{FORMAT}\")")]
    Foreign,
    #[error("state format version {found}, this build reads version {VERSION}")]
    Version { found: String },
    #[error("malformed envelope: {0}")]
    Envelope(String),
    #[error("checksum mismatch: stored {stored}, computed {computed}")]
    Checksum { stored: String, computed: String },
    #[error("state body does not match this build: {0}")]
    Body(String),
}

/// What [`StateStore::load`] found.
#[derive(Debug)]
pub enum Loaded {
    /// No state file (first start, or the directory was emptied).
    Missing,
    Restored(PersistedState),
    /// The file was unusable; it was renamed to `moved_to` (None if even that failed).
    SetAside {
        reason: Rejected,
        moved_to: Option<PathBuf>,
    },
}

/// Encode a state file's full text (pure; `saved_unix_ms` is informational only).
pub fn encode(state: &PersistedState, saved_unix_ms: u64) -> String {
    let body = serde_json::to_string(state).expect("PersistedState serialises (plain data)");
    let env = Envelope {
        format: FORMAT.to_string(),
        version: VERSION,
        saved_unix_ms,
        crc32: format!("{:08x}", CRC32.checksum(body.as_bytes())),
        state: body,
    };
    let mut text = serde_json::to_string(&env).expect("envelope serialises");
    text.push('\n');
    text
}

/// Decode a state file's bytes, checking tag, version and checksum (pure).
pub fn decode(bytes: &[u8]) -> Result<PersistedState, Rejected> {
    let value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| Rejected::NotJson(e.to_string()))?;
    if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
        return Err(Rejected::Foreign);
    }
    match value.get("version") {
        Some(v) if v.as_u64() == Some(u64::from(VERSION)) => {}
        other => {
            return Err(Rejected::Version {
                found: other.map_or_else(|| "missing".to_string(), |v| v.to_string()),
            });
        }
    }
    let env: Envelope =
        serde_json::from_value(value).map_err(|e| Rejected::Envelope(e.to_string()))?;
    let computed = format!("{:08x}", CRC32.checksum(env.state.as_bytes()));
    if !computed.eq_ignore_ascii_case(&env.crc32) {
        return Err(Rejected::Checksum {
            stored: env.crc32,
            computed,
        });
    }
    serde_json::from_str(&env.state).map_err(|e| Rejected::Body(e.to_string()))
}

/// The state directory: atomic saves and a forgiving load.
#[derive(Debug, Clone)]
pub struct StateStore {
    dir: PathBuf,
}

impl StateStore {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `<dir>/state.json`.
    pub fn path(&self) -> PathBuf {
        self.dir.join(STATE_FILE)
    }

    /// Write `state` atomically: temp file, fsync, rename over `state.json`, fsync the
    /// directory. Creates the directory if missing. The previous file stays intact on error.
    pub fn save(&self, state: &PersistedState) -> Result<(), PersistError> {
        let text = encode(state, unix_ms_now());
        decode(text.as_bytes()).map_err(PersistError::NotRoundTrip)?;
        let path = self.path();
        let werr = |source| PersistError::Write {
            path: path.clone(),
            source,
        };
        fs::create_dir_all(&self.dir).map_err(werr)?;
        let tmp = self
            .dir
            .join(format!("{TEMP_PREFIX}{}", std::process::id()));
        let written = (|| {
            let mut f = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .mode(0o600)
                .open(&tmp)?;
            f.write_all(text.as_bytes())?;
            f.sync_all()?;
            drop(f);
            fs::rename(&tmp, &path)?;
            sync_dir(&self.dir)
        })();
        if written.is_err() {
            let _ = fs::remove_file(&tmp);
        }
        written.map_err(werr)
    }

    /// Read `state.json`. Missing file or directory: [`Loaded::Missing`] (the directory is
    /// created by the first save, so a service that fails to start leaves nothing behind).
    /// An unusable file is renamed aside and reported as [`Loaded::SetAside`]. Leftover temp
    /// files of interrupted saves are removed. `Err` only when the file exists but cannot
    /// be read (e.g. permissions): then it is left where it is.
    pub fn load(&self) -> Result<Loaded, PersistError> {
        let path = self.path();
        self.remove_stale_temp_files();
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Loaded::Missing),
            Err(source) => return Err(PersistError::Read { path, source }),
        };
        match decode(&bytes) {
            Ok(state) => Ok(Loaded::Restored(state)),
            Err(reason) => Ok(Loaded::SetAside {
                reason,
                moved_to: self.set_aside(&path),
            }),
        }
    }

    /// Rename an unusable file to `state.json.corrupt-<unix s>` (with `.N` if taken).
    fn set_aside(&self, path: &Path) -> Option<PathBuf> {
        let stamp = unix_ms_now() / 1000;
        let base = format!("{STATE_FILE}.corrupt-{stamp}");
        let target = (0..100)
            .map(|n| match n {
                0 => self.dir.join(&base),
                n => self.dir.join(format!("{base}.{n}")),
            })
            .find(|p| !p.exists())?;
        fs::rename(path, &target).ok()?;
        let _ = sync_dir(&self.dir);
        Some(target)
    }

    fn remove_stale_temp_files(&self) {
        let Ok(entries) = fs::read_dir(&self.dir) else {
            return;
        };
        let ours = format!("{TEMP_PREFIX}{}", std::process::id());
        for entry in entries.flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if name.starts_with(TEMP_PREFIX) && name != ours {
                tracing::debug!(file = %name, "removing temp file of an interrupted save");
                let _ = fs::remove_file(entry.path());
            }
        }
    }
}

/// fsync a directory so that a rename in it is durable.
fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

fn unix_ms_now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
