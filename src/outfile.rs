//! Output files that never harm the user's data: every command that writes a file goes
//! through [`OutFile`] (or [`Output`], which also takes `-` for standard output).
//!
//! - **Refused before anything is opened for writing**: an output that is one of the
//!   command's inputs (the same file by device and inode, so also through symbolic and hard
//!   links, and `-`: standard input or output redirected to or from that file), an output
//!   that is a directory, whose directory does not exist, or that two outputs share.
//! - **Atomic**: a regular file is written to a temporary file in its own directory
//!   (`.NAME.PID-N.tmp.EXT`, created exclusively), synced, and renamed onto the final path
//!   only by [`OutFile::commit`]; the directory is synced after the rename. Until then the
//!   old file, if any, is untouched; an `OutFile` dropped without a commit (an error, a
//!   panic) removes its temporary file, so a failed command leaves no partial output.
//! - **Never over a file a command cannot make again**: without `--force` an existing file
//!   is replaced only if it is empty or one that these commands wrote, of the [`Kind`] the
//!   command writes now (a replay's output log by a replay's, a plot by a plot). Each
//!   output log, NMEA file, plot and GeoJSON written to a file (not `-`, not a device; data
//!   such as a merged drive never) carries its kind and identity (inode, size, modification
//!   time) in the extended attribute [`MARK_ATTRIBUTE`]: invisible to every reader of the
//!   format (a comment line would break python-can's candump reader, NMEA has no comments),
//!   kept by `rename`. A file written over in place, touched or copied (`cp -a` keeps the
//!   attribute, not the inode) no longer matches its mark and is refused: the safe side. An
//!   unmarked file is the user's even where its content looks like ours: the gateway's DR_*
//!   frames recorded with `candump -l`, its NMEA recorded with `gpspipe -r`, a picture. On
//!   a file system without extended attributes (ramfs, tmpfs before Linux 6.6, FAT) the
//!   content decides ([`replaceable`]): the gateway's output log, its dead-reckoned NMEA, a
//!   PNG or SVG, `evaluate`'s GeoJSON. A recorded drive, a truth CSV, a receiver's NMEA, a
//!   table of beacon sites, a configuration, a DBC, anything else is refused always.
//! - A symbolic link as the output is followed: the file it points to is replaced (as a
//!   plain write through the link would), the link stays. An existing output that is not a
//!   regular file (`/dev/null`, a FIFO, a terminal) is written in place: renaming onto it
//!   would replace the device node.
//! - The replaced file keeps its permission bits and, where the process may (root), its owner.
//!
//! Standard output: [`print`] writes to it and returns an error on a closed pipe instead
//! of panicking (as `print!` does); [`is_broken_pipe`] tells the command line to end quietly.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Why an output was refused or could not be written. Every variant names the path.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error(
        "refusing to write {output}: it is the same file as the input {input} (an input is never an output, also with --force): name another output"
    )]
    SameAsInput { output: PathBuf, input: PathBuf },
    #[error("refusing to write {first} and {second}: they are the same file")]
    SameOutputs { first: PathBuf, second: PathBuf },
    #[error("cannot write {path}: it is a directory")]
    IsDirectory { path: PathBuf },
    #[error("cannot write {path}: the directory {dir} does not exist")]
    NoDirectory { path: PathBuf, dir: PathBuf },
    #[error("cannot write {path}: {dir} is not a directory")]
    NotADirectory { path: PathBuf, dir: PathBuf },
    #[error("cannot write {path}: it is a symbolic link to {target}, which does not exist")]
    DanglingLink { path: PathBuf, target: PathBuf },
    #[error("cannot write an output with an empty name")]
    EmptyPath,
    #[error(
        "`-` (standard output) is not possible for this output: name a file (`./-` for a file called -)"
    )]
    DashNotAllowed,
    #[error(
        "{what} `-`: this command reads files, not standard input (only `replay` reads `-`); give the file's path (`./-` for a file called -)"
    )]
    DashInput { what: &'static str },
    #[error(
        "cannot write {path}: it is read-only (not replaced, also with --force): name another output, or make it writable (chmod u+w) to replace it"
    )]
    ReadOnly { path: PathBuf },
    #[error(
        "refusing to replace {path}: it holds {what}, which may be yours (without --force beacon-dr replaces only its own outputs); name another output, or give --force to replace it"
    )]
    NotAnOutput { path: PathBuf, what: &'static str },
    #[error(
        "refusing to replace {path}: it holds {holds} that beacon-dr wrote, but written over or copied since (the mark is not this file's); name another output, or give --force to replace it"
    )]
    Changed { path: PathBuf, holds: &'static str },
    #[error(
        "refusing to replace {path}: it holds {what}; this command replaces only an empty file (what it writes is data for the next step, a merged log counts as a recording): name another output, or give --force to replace it"
    )]
    DataOutput { path: PathBuf, what: &'static str },
    #[error(
        "refusing to replace {path}: it holds {holds}, and this writes {writes}; name another output, or give --force to replace it"
    )]
    OtherKind {
        path: PathBuf,
        holds: &'static str,
        writes: &'static str,
    },
    #[error("cannot check {path}")]
    Stat {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("cannot create a file in {dir} (for {path})")]
    Create {
        path: PathBuf,
        dir: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("cannot create the directory {dir}")]
    CreateDir {
        dir: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
}

impl OutputError {
    fn write(path: &Path, source: io::Error) -> Self {
        OutputError::Write {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// What an output holds: what a command writes into it, and what it may replace without
/// `--force` (a file of the same kind that these commands wrote).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A candump log of the gateway's DR_* output frames (`replay -o`, `demo`).
    OutputLog,
    /// Dead-reckoned NMEA (`replay --nmea`).
    Nmea,
    /// A PNG or SVG plot.
    Plot,
    /// `evaluate --geojson`'s FeatureCollection.
    GeoJson,
    /// Data that is never replaced without `--force`, even when these commands wrote it
    /// (a drive with virtual beacons, a table of beacon sites, a truth table): it is input
    /// to the next step, and may have been edited or surveyed. Not marked.
    Data,
}

impl Kind {
    const MARKED: [Kind; 4] = [Kind::OutputLog, Kind::Nmea, Kind::Plot, Kind::GeoJson];

    /// The value of [`MARK_ATTRIBUTE`] on a file of this kind (none for data).
    fn tag(self) -> Option<&'static [u8]> {
        match self {
            Kind::OutputLog => Some(b"output-log"),
            Kind::Nmea => Some(b"nmea"),
            Kind::Plot => Some(b"plot"),
            Kind::GeoJson => Some(b"geojson"),
            Kind::Data => None,
        }
    }

    /// For messages: "it holds ...", "this writes ...".
    fn describe(self) -> &'static str {
        match self {
            Kind::OutputLog => "a replay's output log",
            Kind::Nmea => "dead-reckoned NMEA",
            Kind::Plot => "a plot",
            Kind::GeoJson => "evaluate's GeoJSON",
            Kind::Data => "data (a drive, a table of sites or a truth table)",
        }
    }
}

/// The extended attribute (`getfattr -n user.beacon-dr.output FILE` shows it) that marks a
/// file these commands wrote, with its [`Kind`]: `output-log`, `nmea`, `plot`, `geojson`.
pub const MARK_ATTRIBUTE: &std::ffi::CStr = c"user.beacon-dr.output";

/// What [`MARK_ATTRIBUTE`] says of an existing file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mark {
    /// Written by these commands, as this kind, and not changed since.
    Ours(Kind),
    /// Marked as this kind, but changed since it was written (written over in place,
    /// touched) or another file (a copy that kept the attribute: `cp -a`, `rsync -X`).
    Changed(Kind),
    /// Not marked (or marked with something no kind is): not ours.
    None,
    /// The file system keeps no extended attributes: the content decides.
    Unsupported,
}

/// The mark's value: the kind, then the file it was written as (inode, size, modification
/// time to the nanosecond), so that the attribute, which stays with the inode, says nothing
/// of other content written into it later, nor of a copy that carries it along.
fn mark_value(kind: Kind, m: &fs::Metadata) -> Option<String> {
    let tag = std::str::from_utf8(kind.tag()?).ok()?;
    Some(format!(
        "{tag} ino={} size={} mtime={}.{:09}",
        m.ino(),
        m.len(),
        m.mtime(),
        m.mtime_nsec()
    ))
}

fn c_path(path: &Path) -> Option<std::ffi::CString> {
    use std::os::unix::ffi::OsStrExt;
    std::ffi::CString::new(path.as_os_str().as_bytes()).ok()
}

/// The mark of the file at `path`, whose metadata is `m`.
fn mark_of(path: &Path, m: &fs::Metadata) -> Mark {
    let Some(c) = c_path(path) else {
        return Mark::None;
    };
    let mut value = [0u8; 128];
    // SAFETY: valid NUL-terminated strings; the buffer's length is passed.
    let n = unsafe {
        libc::getxattr(
            c.as_ptr(),
            MARK_ATTRIBUTE.as_ptr(),
            value.as_mut_ptr().cast(),
            value.len(),
        )
    };
    if n < 0 {
        return match io::Error::last_os_error().raw_os_error() {
            Some(libc::ENOTSUP) => Mark::Unsupported,
            _ => Mark::None,
        };
    }
    let value = String::from_utf8_lossy(&value[..n as usize]).into_owned();
    let tag = value.split(' ').next().unwrap_or("");
    match Kind::MARKED
        .into_iter()
        .find(|k| k.tag() == Some(tag.as_bytes()))
    {
        Some(k) if mark_value(k, m).as_deref() == Some(value.as_str()) => Mark::Ours(k),
        Some(k) => Mark::Changed(k),
        None => Mark::None,
    }
}

/// Marks the temporary output `t` (written and synced, about to be renamed: a rename keeps
/// the inode and the modification time) as `kind`, through its descriptor: the identity
/// read is the one marked. Where the file system keeps no extended attributes the file
/// stays unmarked (it is then told by its content); any other failure is a warning, since
/// a later run will refuse the file.
fn set_mark(t: &File, shown: &Path, kind: Kind) {
    let Some(value) = t.metadata().ok().and_then(|m| mark_value(kind, &m)) else {
        return;
    };
    if let Err(e) = set_attribute(t, MARK_ATTRIBUTE, value.as_bytes())
        && e.raw_os_error() != Some(libc::ENOTSUP)
    {
        tracing::warn!(
            "{}: could not mark it as beacon-dr's ({}: {e}): a later run will need --force to replace it",
            shown.display(),
            MARK_ATTRIBUTE.to_string_lossy()
        );
    }
}

/// Sets the extended attribute `name` of the open file `f` to `value`.
fn set_attribute(f: &File, name: &std::ffi::CStr, value: &[u8]) -> io::Result<()> {
    use std::os::fd::AsRawFd;
    // SAFETY: an open descriptor and a NUL-terminated name; the value's length is passed.
    let set = unsafe {
        libc::fsetxattr(
            f.as_raw_fd(),
            name.as_ptr(),
            value.as_ptr().cast(),
            value.len(),
            0,
        )
    };
    if set == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Whether files in `dir` can carry the mark (a file system with user extended
/// attributes): where not, an output is told by its content alone. For tests and checks.
pub fn marks_kept_in(dir: &Path) -> bool {
    let path = temp_path_for(&dir.join("probe"));
    let Ok(f) = OpenOptions::new().write(true).create_new(true).open(&path) else {
        return false;
    };
    let kept = set_attribute(&f, c"user.beacon-dr.probe", b"1").is_ok();
    let _ = fs::remove_file(&path);
    kept
}

/// Whether the file at `path` (a regular file of `len` bytes, marked `mark`) may be
/// replaced by an output of `kind` without `--force`; `Err` is the refusal, naming `shown`.
fn may_replace(
    shown: &Path,
    path: &Path,
    len: u64,
    mark: Mark,
    kind: Kind,
) -> Result<(), OutputError> {
    if len == 0 {
        return Ok(());
    }
    let not_ours = |what| OutputError::NotAnOutput {
        path: shown.to_path_buf(),
        what,
    };
    let other = |holds: Kind| OutputError::OtherKind {
        path: shown.to_path_buf(),
        holds: holds.describe(),
        writes: kind.describe(),
    };
    let content = || match File::open(path) {
        Ok(f) => replaceable(io::BufReader::with_capacity(SNIFF_BYTES, f)),
        Err(_) => Err("something it cannot read (so it cannot tell what)"),
    };
    if kind == Kind::Data {
        // (its own earlier output too: a merged drive, a table of sites)
        return Err(OutputError::DataOutput {
            path: shown.to_path_buf(),
            what: match (mark, content()) {
                (_, Err(what)) => what,
                (Mark::Ours(k) | Mark::Changed(k), _) => k.describe(),
                (Mark::None, Ok(Some(k))) => unmarked(k),
                (_, Ok(Some(k))) => k.describe(),
                (_, Ok(None)) => "only blank lines and comments",
            },
        });
    }
    match mark {
        // the content is checked too
        Mark::Ours(k) if k == kind => content().map(|_| ()).map_err(not_ours),
        Mark::Ours(k) => Err(other(k)),
        Mark::Changed(k) => Err(OutputError::Changed {
            path: shown.to_path_buf(),
            holds: k.describe(),
        }),
        Mark::None => Err(not_ours(match content() {
            Ok(Some(k)) => unmarked(k),
            Ok(None) => {
                "only blank lines and comments, not written by beacon-dr (no beacon-dr mark)"
            }
            Err(what) => what,
        })),
        Mark::Unsupported => match content() {
            Ok(Some(k)) if k != kind => Err(other(k)),
            Ok(_) => Ok(()),
            Err(what) => Err(not_ours(what)),
        },
    }
}

/// What an unmarked file that looks like one of ours of `kind` is.
fn unmarked(kind: Kind) -> &'static str {
    match kind {
        Kind::OutputLog => {
            "CAN frames like the gateway's outputs that beacon-dr did not write (no beacon-dr mark: recorded from the bus, a copy, or written by a version before 25 Dec 2026)"
        }
        Kind::Nmea => {
            "dead-reckoned NMEA that beacon-dr did not write (no beacon-dr mark: recorded from the gateway, a copy, or written by a version before 25 Dec 2026)"
        }
        Kind::Plot => {
            "a PNG or SVG picture with no beacon-dr mark (your own, a copy, or one a checkout of the repository brought)"
        }
        Kind::GeoJson => "GeoJSON with no beacon-dr mark (your own or a copy)",
        Kind::Data => "data",
    }
}

/// A file's identity: device and inode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FileId {
    dev: u64,
    ino: u64,
    regular: bool,
}

impl FileId {
    fn of(m: &fs::Metadata) -> Self {
        FileId {
            dev: m.dev(),
            ino: m.ino(),
            regular: m.is_file(),
        }
    }
}

fn is_dash(p: &Path) -> bool {
    p == Path::new("-")
}

/// The metadata of file descriptor 0 or 1 (what `-` reads or writes).
fn std_stream_id(stdout: bool) -> Option<FileId> {
    use std::os::fd::AsFd;
    let fd = if stdout {
        io::stdout().as_fd().try_clone_to_owned()
    } else {
        io::stdin().as_fd().try_clone_to_owned()
    };
    let m = File::from(fd.ok()?).metadata().ok()?;
    Some(FileId::of(&m))
}

/// The identity of an input (`-`: standard input); `None` if it cannot be found (the
/// command's own open reports that).
fn input_id(p: &Path) -> Option<FileId> {
    if is_dash(p) {
        std_stream_id(false)
    } else {
        fs::metadata(p).ok().map(|m| FileId::of(&m))
    }
}

/// Refuses `output` if it is the same regular file as one of `inputs`.
fn refuse_inputs(output: &Path, id: FileId, inputs: &[&Path]) -> Result<(), OutputError> {
    if !id.regular {
        return Ok(());
    }
    for input in inputs {
        if input_id(input) == Some(id) {
            let input = if is_dash(input) {
                PathBuf::from("standard input")
            } else {
                input.to_path_buf()
            };
            return Err(OutputError::SameAsInput {
                output: output.to_path_buf(),
                input,
            });
        }
    }
    Ok(())
}

/// Where an output goes, found before anything is opened.
#[derive(Debug)]
enum Target {
    /// A regular file (existing or not) at this resolved path, replaced atomically;
    /// with the existing file's permission bits and owner.
    Atomic {
        path: PathBuf,
        mode: Option<u32>,
        owner: Option<(u32, u32)>,
    },
    /// An existing special file (device, FIFO), written in place.
    InPlace { path: PathBuf },
}

impl Target {
    fn path(&self) -> &Path {
        match self {
            Target::Atomic { path, .. } | Target::InPlace { path } => path,
        }
    }
}

fn stat_err(path: &Path, source: io::Error) -> OutputError {
    OutputError::Stat {
        path: path.to_path_buf(),
        source,
    }
}

/// Resolves `path` (following a symbolic link) and checks it can be an output of `kind`
/// (`force`: an existing file may be replaced whatever it holds).
fn resolve(path: &Path, inputs: &[&Path], kind: Kind, force: bool) -> Result<Target, OutputError> {
    if path.as_os_str().is_empty() {
        return Err(OutputError::EmptyPath);
    }
    match fs::symlink_metadata(path) {
        Ok(lm) => {
            let resolved = if lm.file_type().is_symlink() {
                match fs::canonicalize(path) {
                    Ok(p) => p,
                    Err(e) if e.kind() == io::ErrorKind::NotFound => {
                        let target = fs::read_link(path).unwrap_or_default();
                        return Err(OutputError::DanglingLink {
                            path: path.to_path_buf(),
                            target,
                        });
                    }
                    Err(e) => return Err(stat_err(path, e)),
                }
            } else {
                path.to_path_buf()
            };
            let m = fs::metadata(&resolved).map_err(|e| stat_err(path, e))?;
            if m.is_dir() {
                return Err(OutputError::IsDirectory {
                    path: path.to_path_buf(),
                });
            }
            refuse_inputs(path, FileId::of(&m), inputs)?;
            if m.is_file() && (m.permissions().readonly() || !writable(&resolved)) {
                // renaming onto it would work, but the user made it read-only
                return Err(OutputError::ReadOnly {
                    path: path.to_path_buf(),
                });
            }
            if m.is_file() && !force {
                may_replace(path, &resolved, m.len(), mark_of(&resolved, &m), kind)?;
            }
            if m.is_file() {
                Ok(Target::Atomic {
                    path: resolved,
                    mode: Some(m.permissions().mode() & 0o7777),
                    owner: Some((m.uid(), m.gid())),
                })
            } else {
                Ok(Target::InPlace { path: resolved })
            }
        }
        Err(e)
            if e.kind() == io::ErrorKind::NotFound || e.raw_os_error() == Some(libc::ENOTDIR) =>
        {
            // A new file: its directory must exist (and be one).
            let dir = parent_of(path);
            match fs::metadata(&dir) {
                Ok(m) if m.is_dir() => {}
                Ok(_) => {
                    return Err(OutputError::NotADirectory {
                        path: path.to_path_buf(),
                        dir,
                    });
                }
                Err(e) if e.kind() == io::ErrorKind::NotFound => {
                    return Err(OutputError::NoDirectory {
                        path: path.to_path_buf(),
                        dir,
                    });
                }
                Err(e) if e.raw_os_error() == Some(libc::ENOTDIR) => {
                    return Err(OutputError::NotADirectory {
                        path: path.to_path_buf(),
                        dir,
                    });
                }
                Err(e) => return Err(stat_err(&dir, e)),
            }
            if path.file_name().is_none() {
                // `dir/..` or `/`: a directory after all
                return Err(OutputError::IsDirectory {
                    path: path.to_path_buf(),
                });
            }
            Ok(Target::Atomic {
                path: path.to_path_buf(),
                mode: None,
                owner: None,
            })
        }
        Err(e) => Err(stat_err(path, e)),
    }
}

/// How much of an existing file [`replaceable`] looks at to recognise a plot or GeoJSON.
const SNIFF_BYTES: usize = 16 * 1024;

/// Does the file `r` reads look like one that these commands write and can write again,
/// and of which [`Kind`]? A PNG or SVG plot; `evaluate`'s GeoJSON (features with a
/// `kind`); a candump log whose every line is one of the gateway's output frames (standard
/// ids 0x300..0x30F, what `replay` writes; blank lines and `#` comments aside), or NMEA
/// whose every sentence is one `replay --nmea` writes, read to its end; `None`: nothing
/// but blank lines and comments. `Err` says what it holds instead: a candump log with any
/// other frame is a recorded drive (the one thing a user cannot make again), anything else
/// some data of the user's (a truth CSV, a configuration, a DBC, another program's NMEA or
/// XML). Where the file system keeps marks the content alone never allows a replacement
/// (see the module docs).
pub fn replaceable<R: io::BufRead>(mut r: R) -> Result<Option<Kind>, &'static str> {
    const NOT_OURS: &str = "other data than a plot, its GeoJSON, an output log or NMEA";
    const DRIVE: &str = "a recorded drive (CAN frames other than the gateway's outputs)";
    let head = r.fill_buf().map_err(|_| NOT_OURS)?;
    let text = String::from_utf8_lossy(head);
    let start = text.trim_start();
    if head.starts_with(b"\x89PNG")
        || start.starts_with("<svg")
        || (start.starts_with("<?xml") && start.contains("<svg"))
    {
        return Ok(Some(Kind::Plot));
    }
    if start.starts_with('{') && start.contains("\"features\"") && start.contains("\"kind\"") {
        return Ok(Some(Kind::GeoJson));
    }
    if start.starts_with("$GP") {
        return beacon_dr_nmea(r).map(|()| Some(Kind::Nmea));
    }
    // the simulator's `truth.csv` (`sim::truth::TRUTH_HEADER`; the service build has no
    // simulator, and must still not replace one)
    if start.starts_with("time_s,east_m,north_m,heading_deg,speed_mps,latitude_deg,longitude_deg,")
    {
        return Err("a truth table");
    }
    if start.starts_with("id,latitude_deg,longitude_deg,") {
        return Err(
            "a table of beacon sites (beacons add --sites and simulate write one, but it may be a survey of yours)",
        );
    }
    // the gateway's output frames, every line: `(time) iface 3XX#data`
    let output_frame = |l: &str| {
        let mut t = l.split_whitespace();
        let (Some(time), Some(_iface), Some(frame), None) =
            (t.next(), t.next(), t.next(), t.next())
        else {
            return false;
        };
        let Some((id, data)) = frame.split_once('#') else {
            return false;
        };
        time.starts_with('(')
            && time.ends_with(')')
            && id.len() == 3
            && u16::from_str_radix(id, 16).is_ok_and(|id| (0x300..=0x30F).contains(&id))
            && data.len() <= 16
            && data.bytes().all(|b| b.is_ascii_hexdigit())
    };
    let mut frames = false;
    for line in r.lines() {
        let line = line.map_err(|_| NOT_OURS)?;
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        if !output_frame(l) {
            return Err(if l.starts_with('(') { DRIVE } else { NOT_OURS });
        }
        frames = true;
    }
    Ok(frames.then_some(Kind::OutputLog))
}

/// Is every line one of the NMEA sentences `replay --nmea` writes ([`crate::nmea`]), in
/// exactly its shape, with its checksum: GGA of 15 fields with 00 satellites and quality 6
/// (or 0 without a position), RMC of 13 fields with mode E (N) last, VTG of 10 with mode E
/// (N) last, HDT and GST only after such a GGA. A receiver's log (satellite fixes:
/// quality 1, 2, 4, 5, mode A, D; an NMEA 2.0 RMC; a heading receiver's HDT) is a
/// recording that cannot be made again.
fn beacon_dr_nmea<R: io::BufRead>(r: R) -> Result<(), &'static str> {
    const RECEIVER: &str =
        "NMEA sentences that are not beacon-dr's dead-reckoned ones (a receiver's recording)";
    let mut seen_gga = false;
    for line in r.lines() {
        let line = line.map_err(|_| RECEIVER)?;
        let l = line.trim();
        if l.is_empty() {
            continue;
        }
        let ours = (|| {
            let (body, sum) = l.strip_prefix('$')?.rsplit_once('*')?;
            let sum = u8::from_str_radix(sum, 16).ok()?;
            if crate::nmea::checksum(body.as_bytes()) != sum {
                return None;
            }
            let f: Vec<&str> = body.split(',').collect();
            let mode = |i: usize| f.get(i).is_some_and(|m| *m == "E" || *m == "N");
            let valid = match f[0] {
                "GPGGA" => {
                    seen_gga = f.len() == 15
                        && f[7] == "00"
                        && (f[6] == "6" || (f[6] == "0" && f[2].is_empty()));
                    seen_gga
                }
                "GPRMC" => f.len() == 13 && mode(12),
                "GPVTG" => f.len() == 10 && mode(9),
                "GPHDT" | "GPGST" => seen_gga,
                _ => false,
            };
            valid.then_some(())
        })();
        ours.ok_or(RECEIVER)?;
    }
    Ok(())
}

/// Whether this process may write `path` (its permission bits, for the user we run as;
/// root may write anything, so the caller also honours a file without any write bit).
fn writable(path: &Path) -> bool {
    let Some(c) = c_path(path) else {
        return false;
    };
    // SAFETY: a valid NUL-terminated path; access(2) only reads it.
    unsafe { libc::access(c.as_ptr(), libc::W_OK) == 0 }
}

/// The directory a path's file is in (`.` for a bare name).
fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Checks `path` as [`OutFile::create`] would, creating nothing: for a command that refuses
/// its outputs before it starts its work.
pub fn check(path: &Path, inputs: &[&Path], kind: Kind, force: bool) -> Result<(), OutputError> {
    if is_dash(path) {
        if let Some(id) = std_stream_id(true) {
            refuse_inputs(Path::new("standard output"), id, inputs)?;
        }
        return Ok(());
    }
    resolve(path, inputs, kind, force).map(|_| ())
}

/// [`check`] for an output that must be a file ([`OutFile::create`]: `-` refused).
pub fn check_file(
    path: &Path,
    inputs: &[&Path],
    kind: Kind,
    force: bool,
) -> Result<(), OutputError> {
    if is_dash(path) {
        return Err(OutputError::DashNotAllowed);
    }
    check(path, inputs, kind, force)
}

/// The data-safety checks of a command's outputs, in the order a user needs them: an
/// output that is one of `inputs` first ("it is the same file as the input", also when it
/// is two of the outputs too), then two outputs that are one file.
pub fn refuse_outputs(outputs: &[&Path], inputs: &[&Path]) -> Result<(), OutputError> {
    for out in outputs {
        refuse_input(out, inputs)?;
    }
    refuse_same_outputs(outputs)
}

/// Only the data-safety part of [`check`]: refuses `path` if it is one of `inputs`.
pub fn refuse_input(path: &Path, inputs: &[&Path]) -> Result<(), OutputError> {
    if is_dash(path) {
        return check(path, inputs, Kind::Data, true);
    }
    match fs::metadata(path) {
        Ok(m) => refuse_inputs(path, FileId::of(&m), inputs),
        Err(_) => Ok(()),
    }
}

/// What makes two outputs the same: the file, or for a new one its directory and name.
fn output_key(path: &Path) -> Option<Result<FileId, PathBuf>> {
    if let Ok(m) = fs::metadata(path) {
        return Some(Ok(FileId::of(&m)));
    }
    let dir = fs::canonicalize(parent_of(path)).ok()?;
    Some(Err(dir.join(path.file_name()?)))
}

/// Refuses two of `outputs` that are the same file (`-` is standard output, and only
/// one `-` makes sense: the caller checks that).
pub fn refuse_same_outputs(outputs: &[&Path]) -> Result<(), OutputError> {
    let keys: Vec<_> = outputs
        .iter()
        .map(|p| if is_dash(p) { None } else { output_key(p) })
        .collect();
    for (i, a) in keys.iter().enumerate() {
        for (j, b) in keys.iter().enumerate().skip(i + 1) {
            if a.is_some() && a == b {
                return Err(OutputError::SameOutputs {
                    first: outputs[i].to_path_buf(),
                    second: outputs[j].to_path_buf(),
                });
            }
        }
    }
    Ok(())
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// `.NAME.PID-N.tmp.EXT` beside `path` (the extension kept: plot backends choose their
/// format by it). Long names are shortened so the result stays a valid file name.
fn temp_path_for(path: &Path) -> PathBuf {
    use std::os::unix::ffi::OsStrExt;
    let name = path.file_name().map(|n| n.as_bytes()).unwrap_or(b"out");
    let name = String::from_utf8_lossy(&name[..name.len().min(120)]).into_owned();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .filter(|e| e.len() <= 16)
        .unwrap_or_default();
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    parent_of(path).join(format!(".{name}.{}-{n}.tmp{ext}", std::process::id()))
}

/// An output file being written; see the module docs.
#[derive(Debug)]
pub struct OutFile {
    /// The path the user gave (for messages).
    shown: PathBuf,
    target: Target,
    /// The temporary file (atomic targets), removed on drop unless committed, and its
    /// entry in [`interrupted`]'s list.
    temp: Option<PathBuf>,
    slot: Option<usize>,
    file: File,
    kind: Kind,
}

impl OutFile {
    /// Checks `path` against `inputs` (which may contain `-`) and opens it for writing an
    /// output of `kind` (which the committed file is marked with); `force`: an existing file
    /// may be replaced whatever it holds. Nothing is created or changed when this fails.
    pub fn create(
        path: &Path,
        inputs: &[&Path],
        kind: Kind,
        force: bool,
    ) -> Result<Self, OutputError> {
        if is_dash(path) {
            return Err(OutputError::DashNotAllowed);
        }
        let target = resolve(path, inputs, kind, force)?;
        match &target {
            Target::InPlace { path: p } => {
                let file = OpenOptions::new()
                    .write(true)
                    .open(p)
                    .map_err(|e| OutputError::write(path, e))?;
                Ok(OutFile {
                    shown: path.to_path_buf(),
                    target,
                    temp: None,
                    slot: None,
                    file,
                    kind,
                })
            }
            Target::Atomic {
                path: p,
                mode,
                owner,
            } => {
                let temp = temp_path_for(p);
                let (mode, owner) = (*mode, *owner);
                let mut opts = OpenOptions::new();
                opts.write(true).create_new(true);
                let file = opts.open(&temp).map_err(|e| OutputError::Create {
                    path: path.to_path_buf(),
                    dir: parent_of(p),
                    source: e,
                })?;
                let out = OutFile {
                    shown: path.to_path_buf(),
                    slot: interrupted::register(&temp),
                    temp: Some(temp),
                    file,
                    target,
                    kind,
                };
                // the replaced file's owner (root replacing a user's file must not make
                // it root's); where that is not allowed (another user's file in a
                // directory we may write), the file becomes ours, as any new file would.
                // Before the mode: a change of owner clears set-id bits.
                if let Some((uid, gid)) = owner {
                    let _ = std::os::unix::fs::fchown(&out.file, Some(uid), Some(gid));
                }
                if let Some(mode) = mode {
                    out.file
                        .set_permissions(fs::Permissions::from_mode(mode))
                        .map_err(|e| OutputError::write(path, e))?;
                }
                Ok(out)
            }
        }
    }

    /// Creates `dir` (and its parents) if missing: the directory of several outputs.
    pub fn create_dir(dir: &Path) -> Result<(), OutputError> {
        match fs::metadata(dir) {
            Ok(m) if m.is_dir() => Ok(()),
            Ok(_) => Err(OutputError::NotADirectory {
                path: dir.to_path_buf(),
                dir: dir.to_path_buf(),
            }),
            Err(_) => fs::create_dir_all(dir).map_err(|e| OutputError::CreateDir {
                dir: dir.to_path_buf(),
                source: e,
            }),
        }
    }

    /// The path the user asked for.
    pub fn path(&self) -> &Path {
        &self.shown
    }

    /// The path being written now (the temporary file), for writers that open a path
    /// themselves (the plot backends). It keeps the final path's extension.
    pub fn write_path(&self) -> &Path {
        self.temp.as_deref().unwrap_or(self.target.path())
    }

    /// An error writing this output, naming it.
    pub fn error(&self, source: io::Error) -> OutputError {
        OutputError::write(&self.shown, source)
    }

    /// Syncs the data; renames the temporary file onto the final path.
    pub fn commit(self) -> Result<(), OutputError> {
        commit_all(vec![self])
    }
}

impl Write for OutFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl Drop for OutFile {
    fn drop(&mut self) {
        if let Some(t) = self.temp.take() {
            let _ = fs::remove_file(t);
        }
        interrupted::forget(self.slot.take());
    }
}

/// Temporary files an interrupted command leaves no trace of: [`remove_temporary_files_on_signal`]
/// makes SIGINT, SIGTERM and SIGHUP remove every [`OutFile`]'s temporary file that is not
/// committed or dropped yet, then end the process as the signal would have. The list is a
/// fixed array of C strings read by the handler without locks or allocation (`unlink` is
/// async-signal-safe); a path stays allocated once listed (a handler may be reading it),
/// a few hundred bytes per output file of a command.
mod interrupted {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    use std::path::Path;
    use std::ptr::null_mut;
    use std::sync::atomic::{AtomicPtr, Ordering::SeqCst};

    const SLOTS: usize = 64;
    static TEMPS: [AtomicPtr<libc::c_char>; SLOTS] = [const { AtomicPtr::new(null_mut()) }; SLOTS];

    /// Lists `path`; None if the list is full (the file is then left to the usual drop).
    pub fn register(path: &Path) -> Option<usize> {
        let c = CString::new(path.as_os_str().as_bytes()).ok()?.into_raw();
        let slot = TEMPS
            .iter()
            .position(|s| s.compare_exchange(null_mut(), c, SeqCst, SeqCst).is_ok());
        if slot.is_none() {
            // SAFETY: `c` came from `into_raw` above and was never shared.
            drop(unsafe { CString::from_raw(c) });
        }
        slot
    }

    /// Takes a path off the list (its file was renamed or removed).
    pub fn forget(slot: Option<usize>) {
        if let Some(i) = slot {
            TEMPS[i].store(null_mut(), SeqCst);
        }
    }

    extern "C" fn on_signal(sig: libc::c_int) {
        for s in &TEMPS {
            let p = s.load(SeqCst);
            if !p.is_null() {
                // SAFETY: a NUL-terminated path that is never freed; unlink(2) is
                // async-signal-safe.
                unsafe { libc::unlink(p) };
            }
        }
        // SAFETY: signal(2) and raise(2) are async-signal-safe: the default action (end
        // the process, with the signal as its status) as if no handler had been set.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
            libc::raise(sig);
        }
    }

    /// For a signal the process was started with ignored (`nohup` ignores SIGHUP, a
    /// shell's `cmd &` SIGINT), nothing changes: it stays ignored.
    pub fn install() {
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            // SAFETY: the handler only does async-signal-safe work (above); the previous
            // disposition is put back at once if it was "ignore".
            unsafe {
                let before = libc::signal(sig, on_signal as *const () as libc::sighandler_t);
                if before == libc::SIG_IGN {
                    libc::signal(sig, libc::SIG_IGN);
                }
            }
        }
    }
}

/// See [`interrupted`]: for the commands that write files (not `run`, whose signals end
/// its loop and save its state).
pub fn remove_temporary_files_on_signal() {
    interrupted::install();
}

/// Commits several outputs together: all are synced before the first is renamed, so a
/// failure to write any of them leaves every final path as it was.
pub fn commit_all(files: Vec<OutFile>) -> Result<(), OutputError> {
    for f in &files {
        let Some(temp) = &f.temp else {
            continue;
        };
        // Synced and marked through the path, opened anew (not following a link): a
        // backend may have replaced the file we created.
        use std::os::unix::fs::OpenOptionsExt;
        let t = OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NOFOLLOW)
            .open(temp)
            .map_err(|e| f.error(e))?;
        t.sync_all().map_err(|e| f.error(e))?;
        set_mark(&t, &f.shown, f.kind);
    }
    let mut dirs = Vec::new();
    for mut f in files {
        let Some(temp) = f.temp.take() else {
            continue;
        };
        let dest = f.target.path().to_path_buf();
        let renamed = fs::rename(&temp, &dest);
        if renamed.is_err() {
            let _ = fs::remove_file(&temp);
        }
        interrupted::forget(f.slot.take());
        if let Err(e) = renamed {
            return Err(f.error(e));
        }
        let dir = parent_of(&dest);
        if !dirs.contains(&dir) {
            dirs.push(dir);
        }
    }
    for dir in dirs {
        // The rename is durable once the directory is synced (not every file system
        // supports that; the data itself is already synced).
        let _ = File::open(&dir).and_then(|d| d.sync_all());
    }
    Ok(())
}

/// An output that may be `-` (standard output, written as it comes) or a file.
pub enum Output {
    Stdout(io::StdoutLock<'static>),
    File(OutFile),
}

impl Output {
    /// Like [`OutFile::create`]; `-` is standard output, refused if it is redirected to one
    /// of `inputs`.
    pub fn create(
        path: &Path,
        inputs: &[&Path],
        kind: Kind,
        force: bool,
    ) -> Result<Self, OutputError> {
        if is_dash(path) {
            if let Some(id) = std_stream_id(true) {
                refuse_inputs(Path::new("standard output"), id, inputs)?;
            }
            return Ok(Output::Stdout(io::stdout().lock()));
        }
        OutFile::create(path, inputs, kind, force).map(Output::File)
    }

    /// Flushes standard output, or commits the file.
    pub fn commit(self) -> Result<(), OutputError> {
        match self {
            Output::Stdout(mut s) => s.flush().map_err(|e| OutputError::Write {
                path: "standard output".into(),
                source: e,
            }),
            Output::File(f) => f.commit(),
        }
    }
}

impl Write for Output {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            Output::Stdout(s) => s.write(buf),
            Output::File(f) => f.write(buf),
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        match self {
            Output::Stdout(s) => s.flush(),
            Output::File(f) => f.flush(),
        }
    }
}

/// Refuses `-` where a command reads a file, not a stream (it reads it twice, or seeks):
/// "cannot open -" would not say that only `replay` reads standard input. `what` names
/// the argument (`the log`, `--truth`).
pub fn refuse_standard_input(path: &Path, what: &'static str) -> Result<(), OutputError> {
    if path == Path::new("-") {
        return Err(OutputError::DashInput { what });
    }
    Ok(())
}

/// Writes `text` to standard output and flushes it: a closed pipe is an error
/// (see [`is_broken_pipe`]), not a panic.
pub fn print(text: &str) -> io::Result<()> {
    let mut out = io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()
}

/// Writes `text` to standard error, ignoring failures (a closed stderr must not stop a
/// command that is doing its job).
pub fn eprint(text: &str) {
    let _ = io::stderr().lock().write_all(text.as_bytes());
}

/// Whether an error (or one of its causes) is a closed pipe.
pub fn is_broken_pipe(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<io::Error>()
            && io.kind() == io::ErrorKind::BrokenPipe
        {
            return true;
        }
        cur = err.source();
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_commit_replaces_the_file_and_a_drop_leaves_it_untouched() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("out.log");
        fs::write(&p, "old").unwrap();
        let mut f = OutFile::create(&p, &[], Kind::Data, true).unwrap();
        f.write_all(b"new").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"old");
        drop(f);
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(names(d.path()), ["out.log"]);
        let mut f = OutFile::create(&p, &[], Kind::Data, true).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"new");
        assert_eq!(names(d.path()), ["out.log"]);
    }

    #[test]
    fn the_input_is_refused_by_inode_through_links() {
        let d = tempfile::tempdir().unwrap();
        let input = d.path().join("in.log");
        fs::write(&input, "drive").unwrap();
        let hard = d.path().join("hard.log");
        fs::hard_link(&input, &hard).unwrap();
        let soft = d.path().join("soft.log");
        std::os::unix::fs::symlink(&input, &soft).unwrap();
        for out in [&input, &hard, &soft] {
            let e = OutFile::create(out, &[input.as_path()], Kind::Data, true).unwrap_err();
            assert!(matches!(e, OutputError::SameAsInput { .. }), "{e}");
            let e = OutFile::create(&input, &[out.as_path()], Kind::Data, true).unwrap_err();
            assert!(matches!(e, OutputError::SameAsInput { .. }), "{e}");
        }
        assert_eq!(fs::read(&input).unwrap(), b"drive");
        assert_eq!(names(d.path()), ["hard.log", "in.log", "soft.log"]);
    }

    /// Root replacing a user's file leaves it the user's (else the user could no longer
    /// replace their own output). Checked where the tests run as root, as CI's do.
    #[test]
    fn a_replaced_file_keeps_its_owner() {
        // SAFETY: geteuid(2) has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("skipped: needs root, to give a file to another user");
            return;
        }
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("theirs.log");
        fs::write(&p, "old").unwrap();
        std::os::unix::fs::chown(&p, Some(65534), Some(65534)).unwrap();
        let mut f = OutFile::create(&p, &[], Kind::OutputLog, true).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        let m = fs::metadata(&p).unwrap();
        assert_eq!((m.uid(), m.gid()), (65534, 65534));
        assert_eq!(fs::read(&p).unwrap(), b"new");
    }

    #[test]
    fn a_symlinked_output_replaces_its_target_and_keeps_the_link() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("target.log");
        fs::write(&target, "old").unwrap();
        fs::set_permissions(&target, fs::Permissions::from_mode(0o640)).unwrap();
        let link = d.path().join("link.log");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let mut f = OutFile::create(&link, &[], Kind::Data, true).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert!(
            fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(fs::read(&target).unwrap(), b"new");
        assert_eq!(
            fs::metadata(&target).unwrap().permissions().mode() & 0o777,
            0o640
        );
    }

    #[test]
    fn bad_places_are_named_and_nothing_is_created() {
        let d = tempfile::tempdir().unwrap();
        let e = OutFile::create(d.path(), &[], Kind::Data, true).unwrap_err();
        assert!(matches!(e, OutputError::IsDirectory { .. }), "{e}");
        let e =
            OutFile::create(&d.path().join("no/such/out.log"), &[], Kind::Data, true).unwrap_err();
        assert!(matches!(e, OutputError::NoDirectory { .. }), "{e}");
        fs::write(d.path().join("file"), "x").unwrap();
        let e = OutFile::create(&d.path().join("file/out.log"), &[], Kind::Data, true).unwrap_err();
        assert!(matches!(e, OutputError::NotADirectory { .. }), "{e}");
        std::os::unix::fs::symlink(d.path().join("gone"), d.path().join("dangling")).unwrap();
        let e = OutFile::create(&d.path().join("dangling"), &[], Kind::Data, true).unwrap_err();
        assert!(matches!(e, OutputError::DanglingLink { .. }), "{e}");
        assert!(matches!(
            OutFile::create(Path::new(""), &[], Kind::Data, true),
            Err(OutputError::EmptyPath)
        ));
        assert!(matches!(
            OutFile::create(Path::new("-"), &[], Kind::Data, true),
            Err(OutputError::DashNotAllowed)
        ));
        assert_eq!(names(d.path()), ["dangling", "file"]);
    }

    #[test]
    fn only_what_a_command_can_write_again_is_replaced_without_force() {
        let again: [&[u8]; 6] = [
            b"",
            b"(1700000000.000000) can1 301#0011223344556677\r\n\n# a note\n(1700000000.100000) can1 306#00\n",
            b"<?xml version=\"1.0\"?>\n<svg width=\"10\">",
            b"<svg width=\"1200\" height=\"1500\">",
            b"\x89PNG\r\n\x1a\n....",
            b"{\n  \"features\": [\n {\"properties\": {\"kind\": \"estimate\"}}",
        ];
        for head in again {
            assert!(
                replaceable(head).is_ok(),
                "{:?}",
                String::from_utf8_lossy(head)
            );
        }
        // a recording: the gateway's outputs among sensor frames are still a recording,
        // however late the first sensor frame comes
        let mut drive = b"(1700000000.010000) can0 301#00\n".repeat(2000);
        drive.extend_from_slice(b"(1700000100.000000) can0 120#0011\n");
        assert!(
            replaceable(&drive[..])
                .unwrap_err()
                .contains("recorded drive")
        );
        for other in [
            &b"(1700000000.000000) can0 00000300#00\n"[..], // an extended id
            b"(1700000000.000000) can0 300##0112233\n",     // CAN FD
            b"(1700000000.000000) can0 300#00\n  1700000000.1  can0  120   [2]  00 11\n",
        ] {
            assert!(
                replaceable(other).is_err(),
                "{:?}",
                String::from_utf8_lossy(other)
            );
        }
        for data in [
            &b"time_s,east_m,north_m\n0,0,0\n"[..],
            b"[gateway]\nstate_dir = \"/var/lib/beacon-dr\"\n",
            b"VERSION \"\"\nBO_ 36 KINEMATICS: 8 XXX\n",
            b"{\"not\": \"geojson\"}",
            b"<?xml version=\"1.0\"?>\n<gpx version=\"1.1\">",
            b"\xff\xfe\x00garbage",
        ] {
            let e = replaceable(data).unwrap_err();
            assert!(
                e.contains("other data than a plot, its GeoJSON, an output log or NMEA"),
                "{e}: {:?}",
                String::from_utf8_lossy(data)
            );
        }

        // NMEA: what `replay --nmea` writes is made again; a receiver's fixes are not
        let nmea = |bodies: &[&str]| -> Vec<u8> {
            let mut text = String::new();
            for b in bodies {
                let sum = crate::nmea::checksum(b.as_bytes());
                text.push_str(&format!("${b}*{sum:02X}\r\n"));
            }
            text.into_bytes()
        };
        // what the writer makes of epochs without a position, with one beacon, calibrated
        let mut writer = crate::nmea::SentenceWriter::new();
        let mut written = String::new();
        for (mode, position) in [
            (0, None),
            (1, Some((34.7, 137.7))),
            (3, Some((34.7, 137.7))),
        ] {
            written.push_str(writer.epoch(&crate::nmea::Fix {
                t_us: 1_700_000_123_456_789,
                position,
                heading_deg: 91.25,
                speed_mps: 10.0,
                mode,
                error_radius_m: 2.4,
                sigma: None,
            }));
        }
        assert_eq!(
            replaceable(written.as_bytes()),
            Ok(Some(Kind::Nmea)),
            "{written}"
        );
        let ours = [
            "GPGGA,221523.45,3540.874202,N,13946.027518,E,6,00,0.129,,M,,M,,",
            "GPRMC,221523.45,A,3540.874202,N,13946.027518,E,19.44,91.25,141123,,,E",
            "GPVTG,91.25,T,,M,19.44,N,36.00,K,E",
        ];
        for receiver in [
            "GPGGA,221523.45,3540.874202,N,13946.027518,E,1,08,0.9,12.0,M,,M,,",
            "GPRMC,221523.45,A,3540.874202,N,13946.027518,E,19.44,91.25,141123,,,A",
            "GPGSV,3,1,11,01,45,120,42",
            // NMEA 2.0 RMC (no mode field): its last field is the variation's E or W
            "GPRMC,221523.45,A,3540.874202,N,13946.027518,E,19.44,91.25,141123,003.1,E",
        ] {
            let mut log = nmea(&ours[..3]);
            log.extend(nmea(&[receiver]));
            assert!(
                replaceable(&log[..])
                    .unwrap_err()
                    .contains("receiver's recording"),
                "{receiver}"
            );
        }
        // a heading receiver's log of HDT alone, a receiver's GGA without a fix
        for receiver in [
            &["GPHDT,91.25,T", "GPHDT,91.30,T"][..],
            &["GPGGA,221523.45,3540.8742,N,13946.0275,E,0,04,,,M,,M,,"][..],
        ] {
            assert!(replaceable(&nmea(receiver)[..]).is_err(), "{receiver:?}");
        }
        // a sentence whose checksum is wrong is not one we wrote
        let mut bad_sum = written.into_bytes();
        let n = bad_sum.len();
        bad_sum[n - 3] ^= 1;
        assert!(replaceable(&bad_sum[..]).is_err());
        let sites =
            b"id,latitude_deg,longitude_deg,east_m,north_m,spoofed\n101,34.7,137.7,0,0,false\n";
        assert!(
            replaceable(&sites[..])
                .unwrap_err()
                .contains("beacon sites")
        );

        let d = tempfile::tempdir().unwrap();
        let truth = d.path().join("truth.csv");
        fs::write(&truth, "time_s,east_m\n0,0\n").unwrap();
        let e = OutFile::create(&truth, &[], Kind::OutputLog, false).unwrap_err();
        assert!(matches!(e, OutputError::NotAnOutput { .. }), "{e}");
        assert!(e.to_string().contains("--force"), "{e}");
        assert!(check(&truth, &[], Kind::OutputLog, false).is_err());
        // --force replaces it
        let mut f = OutFile::create(&truth, &[], Kind::Data, true).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert_eq!(fs::read(&truth).unwrap(), b"new");
    }

    /// Writes `text` to `path` through an output of `kind`, without --force.
    fn write_as(path: &Path, kind: Kind, text: &str) -> Result<(), OutputError> {
        let mut f = OutFile::create(path, &[], kind, false)?;
        f.write_all(text.as_bytes()).unwrap();
        f.commit()
    }

    const DR_FRAMES: &str = "(1700000000.000000) can0 301#0011223344556677\n";

    #[test]
    fn only_a_file_this_program_marked_is_replaced_and_only_by_its_kind() {
        let d = tempfile::tempdir().unwrap();
        if !marks_kept_in(d.path()) {
            eprintln!(
                "skipped: {} keeps no user extended attributes (the content decides there: the next test)",
                d.path().display()
            );
            return;
        }
        let out = d.path().join("out.log");
        let mark = |p: &Path| mark_of(p, &fs::metadata(p).unwrap());
        write_as(&out, Kind::OutputLog, DR_FRAMES).unwrap();
        assert_eq!(mark(&out), Mark::Ours(Kind::OutputLog));
        // a replay's output again: replaced, and still marked
        write_as(&out, Kind::OutputLog, DR_FRAMES).unwrap();
        assert_eq!(mark(&out), Mark::Ours(Kind::OutputLog));
        // another command's output (a plot, NMEA) does not replace it, nor data
        for kind in [Kind::Plot, Kind::Nmea] {
            let e = write_as(&out, kind, "x").unwrap_err();
            assert!(matches!(e, OutputError::OtherKind { .. }), "{e}");
            assert!(e.to_string().contains("a replay's output log"), "{e}");
        }
        let e = write_as(&out, Kind::Data, "x").unwrap_err();
        assert!(matches!(e, OutputError::DataOutput { .. }), "{e}");
        assert!(
            e.to_string().contains("it holds a replay's output log;"),
            "{e}"
        );
        assert_eq!(fs::read_to_string(&out).unwrap(), DR_FRAMES);
        // the same frames recorded by candump (`candump -l can0,300:7F8`), a picture,
        // NMEA recorded from the gateway by gpspipe: not marked, so the user's
        let recorded = d.path().join("candump-2026-12-25.log");
        fs::write(&recorded, DR_FRAMES).unwrap();
        let photo = d.path().join("photo.png");
        fs::write(&photo, b"\x89PNG\r\n\x1a\n....").unwrap();
        for (path, kind) in [(&recorded, Kind::OutputLog), (&photo, Kind::Plot)] {
            assert_eq!(mark(path), Mark::None);
            let e = write_as(path, kind, "new").unwrap_err();
            assert!(matches!(e, OutputError::NotAnOutput { .. }), "{e}");
            assert!(e.to_string().contains("no beacon-dr mark"), "{e}");
        }
        assert_eq!(fs::read_to_string(&recorded).unwrap(), DR_FRAMES);
        // the mark is the file's as written: the same kind of content written over it in
        // place (`candump -L > out.log`), a copy that kept the attribute (`cp -a`), a touch
        let copy = d.path().join("copy.log");
        let kept = std::process::Command::new("cp")
            .arg("-a")
            .arg(&out)
            .arg(&copy)
            .status()
            .unwrap();
        assert!(kept.success());
        let stamp = fs::metadata(&out).unwrap().modified().unwrap();
        let later = stamp + std::time::Duration::from_secs(1);
        let touched = d.path().join("touched.log");
        write_as(&touched, Kind::OutputLog, DR_FRAMES).unwrap();
        File::options()
            .write(true)
            .open(&touched)
            .unwrap()
            .set_modified(later)
            .unwrap();
        // (valid frames of another length: only the mark can tell)
        fs::write(&out, DR_FRAMES.repeat(2)).unwrap();
        for path in [&out, &copy, &touched] {
            let m = fs::metadata(path).unwrap();
            assert_eq!(
                mark_of(path, &m),
                Mark::Changed(Kind::OutputLog),
                "{path:?}"
            );
            let e = write_as(path, Kind::OutputLog, "new").unwrap_err();
            assert!(
                e.to_string().contains("written over or copied since"),
                "{e}"
            );
        }
        assert_eq!(fs::read_to_string(&out).unwrap(), DR_FRAMES.repeat(2));
        // a marked file someone appended a drive to (by a rename onto it, so the mark
        // would fit) is theirs: the content is checked too
        let appended = d.path().join("appended.log");
        write_as(&appended, Kind::OutputLog, DR_FRAMES).unwrap();
        let mut f = OpenOptions::new().append(true).open(&appended).unwrap();
        f.write_all(b"(1700000001.000000) can0 120#0011\n").unwrap();
        drop(f);
        let e = may_replace(
            &appended,
            &appended,
            1,
            Mark::Ours(Kind::OutputLog),
            Kind::OutputLog,
        )
        .unwrap_err();
        assert!(e.to_string().contains("recorded drive"), "{e}");
        assert_eq!(mark(&appended), Mark::Changed(Kind::OutputLog));
        // an empty file is anyone's
        let empty = d.path().join("empty.svg");
        fs::write(&empty, "").unwrap();
        write_as(&empty, Kind::Plot, "<svg>").unwrap();
    }

    #[test]
    fn without_marks_the_content_and_its_kind_decide() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("out.log");
        fs::write(&out, DR_FRAMES).unwrap();
        let unmarked = |kind| may_replace(&out, &out, 1, Mark::Unsupported, kind);
        unmarked(Kind::OutputLog).unwrap();
        assert!(matches!(
            unmarked(Kind::Plot),
            Err(OutputError::OtherKind { .. })
        ));
        fs::write(&out, "(1700000001.000000) can0 120#0011\n").unwrap();
        let e = unmarked(Kind::OutputLog).unwrap_err();
        assert!(e.to_string().contains("recorded drive"), "{e}");
    }

    #[test]
    fn a_device_is_written_in_place() {
        let mut f = OutFile::create(Path::new("/dev/null"), &[], Kind::Data, true).unwrap();
        f.write_all(b"gone").unwrap();
        f.commit().unwrap();
        use std::os::unix::fs::FileTypeExt;
        assert!(
            fs::metadata("/dev/null")
                .unwrap()
                .file_type()
                .is_char_device()
        );
    }

    #[test]
    fn two_outputs_on_one_file_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("a.svg");
        let b = d.path().join(".").join("a.svg");
        let e = refuse_same_outputs(&[&a, &b]).unwrap_err();
        assert!(matches!(e, OutputError::SameOutputs { .. }), "{e}");
        refuse_same_outputs(&[&a, &d.path().join("b.svg")]).unwrap();
    }

    #[test]
    fn the_temporary_file_keeps_the_extension() {
        let t = temp_path_for(Path::new("dir/drive.PNG"));
        assert!(t.to_string_lossy().starts_with("dir/.drive.PNG."));
        assert_eq!(t.extension().unwrap(), "PNG");
        let long = "x".repeat(250) + ".svg";
        let t = temp_path_for(Path::new(&long));
        assert!(t.file_name().unwrap().len() < 200);
        assert_eq!(t.extension().unwrap(), "svg");
    }
}
