//! The command line as a careless or hostile user meets it. Every case runs the real
//! binary and checks the exit code, the message, and that no input was harmed and no
//! partial output left behind (the input's bytes unchanged, no stray temporary files).
//!
//! - outputs: the input as the output (by name, hard link, symbolic link, `-`), a missing
//!   or read-only directory, a directory as the output, an existing output kept on failure;
//! - replay's input: empty, binary, a directory, plain `candump` output, too many bad
//!   lines, a truncated last line, CRLF, NUL bytes, a gigantic line;
//! - the configuration: nan, inf, -0, out of range, unknown keys, wrong types;
//! - errors: one message, no backtrace unless asked, closed pipes;
//! - evaluate: the wrong log, the wrong truth, a failing optional file;
//! - demo: an unknown scenario, no value printed as "-";
//! - a new user's review: every `--config` checked as `run` checks it, `beacons add` with
//!   another drive's truth, `vehicle check`'s status, a replay without motion input,
//!   readable `demo` argument errors, `simulate` into a directory that is not empty.

use std::fs;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

mod car_common;
use car_common::{CAR_DBC, CAR_TOML};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_beacon-dr"));
    c.env_remove("RUST_LOG").env_remove("RUST_BACKTRACE");
    c
}

/// What a run of the binary did.
#[derive(Debug)]
struct Ran {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn run_in(dir: &Path, args: &[&str]) -> Ran {
    run_cmd(bin().current_dir(dir).args(args))
}

/// [`run_in`] with the arguments `base` and then `extra` (a test's command, varied).
fn run_in_with(dir: &Path, base: &[&str], extra: &[&str]) -> Ran {
    run_cmd(bin().current_dir(dir).args(base).args(extra))
}

fn run_cmd(c: &mut Command) -> Ran {
    let out = c.output().expect("the binary runs");
    Ran {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

impl Ran {
    /// Failed with exit 1 and exactly one error line containing every one of `parts`
    /// (and no panic, no backtrace).
    fn fails_with(&self, parts: &[&str]) {
        self.fails_with_status(1, parts);
    }

    /// ... with exit `code`.
    fn fails_with_status(&self, code: i32, parts: &[&str]) {
        assert_eq!(self.code, Some(code), "{self:#?}");
        let errors: Vec<&str> = self
            .stderr
            .lines()
            .filter(|l| l.starts_with("error: "))
            .collect();
        assert_eq!(errors.len(), 1, "one error line: {self:#?}");
        for p in parts {
            assert!(errors[0].contains(p), "`{p}` in {:?}", errors[0]);
        }
        self.no_panic();
    }

    fn succeeds(&self) {
        assert_eq!(self.code, Some(0), "{self:#?}");
        self.no_panic();
    }

    fn no_panic(&self) {
        for bad in ["panicked", "backtrace", "RUST_BACKTRACE"] {
            assert!(!self.stderr.contains(bad), "{bad}: {}", self.stderr);
        }
    }
}

/// One simulated drive and its replay, made once: `input.log`, `truth.csv`, `beacons.csv`,
/// `scenario.json`, `out.log`; and `other-truth.csv`, the truth of another seed.
fn drive() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let sc = beacon_dr::sim::scenarios::by_name("test-course").unwrap();
        let run = beacon_dr::sim::simulate(&sc, 1);
        beacon_dr::sim::cli::write_run(dir.path(), &sc, &run).unwrap();
        let input = fs::File::open(dir.path().join("input.log")).unwrap();
        let out = fs::File::create(dir.path().join("out.log")).unwrap();
        let cfg = beacon_dr::config::Config::default();
        beacon_dr::gateway::replay::replay_stream(
            &cfg,
            std::io::BufReader::new(input),
            out,
            "can0",
            |_| {},
        )
        .unwrap();
        let other = beacon_dr::sim::simulate(&sc, 2);
        beacon_dr::sim::truth::write_truth_csv(&dir.path().join("other-truth.csv"), &other.truth)
            .unwrap();
        dir
    })
    .path()
}

/// A fresh directory with a copy of the drive's `input.log` (and the other files named).
fn workdir(files: &[&str]) -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    for f in ["input.log"].iter().chain(files) {
        fs::copy(drive().join(f), d.path().join(f)).unwrap();
    }
    d
}

/// The directory's entries with their contents, to compare before and after.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().into_owned();
            let ft = fs::symlink_metadata(e.path()).unwrap().file_type();
            let content = if ft.is_file() {
                fs::read(e.path()).unwrap()
            } else if ft.is_symlink() {
                format!("-> {}", fs::read_link(e.path()).unwrap().display()).into_bytes()
            } else {
                b"<dir>".to_vec()
            };
            (name, content)
        })
        .collect();
    v.sort();
    v
}

fn no_temp_files(dir: &Path) {
    for (name, _) in snapshot(dir) {
        assert!(!name.contains(".tmp"), "stray temporary file {name}");
    }
}

fn write(path: &Path, text: &[u8]) {
    fs::write(path, text).unwrap();
}

/// A directory this process cannot create files in (root ignores permission bits, then
/// /sys serves: it refuses new files to everyone); `None` if there is none.
fn unwritable_dir(base: &Path) -> Option<PathBuf> {
    let ro = base.join("ro");
    fs::create_dir(&ro).unwrap();
    fs::set_permissions(&ro, fs::Permissions::from_mode(0o555)).unwrap();
    let probe = |d: &Path| {
        let p = d.join(".probe");
        let ok = fs::File::create(&p).is_ok();
        let _ = fs::remove_file(&p);
        !ok
    };
    [ro, PathBuf::from("/sys")].into_iter().find(|d| probe(d))
}

// ---------------------------------------------------------------------------------------
// 1. Never lose a user's data

#[test]
fn replay_refuses_to_write_its_input_by_name_hard_link_or_symbolic_link() {
    let d = workdir(&[]);
    fs::hard_link(d.path().join("input.log"), d.path().join("hard.log")).unwrap();
    std::os::unix::fs::symlink("input.log", d.path().join("soft.log")).unwrap();
    let before = snapshot(d.path());
    for (input, output) in [
        ("input.log", "input.log"),
        ("input.log", "./input.log"),
        ("input.log", "hard.log"),
        ("input.log", "soft.log"),
        ("soft.log", "input.log"),
        ("hard.log", "soft.log"),
    ] {
        run_in(d.path(), &["replay", input, "-o", output]).fails_with(&[
            "refusing to write",
            output,
            "it is the same file as the input",
        ]);
        assert_eq!(snapshot(d.path()), before, "{input} -> {output}");
    }
}

#[test]
fn replay_refuses_standard_input_or_output_redirected_to_its_files() {
    let d = workdir(&[]);
    let input = d.path().join("input.log");
    let before = snapshot(d.path());
    // `beacon-dr replay - -o input.log < input.log`
    run_cmd(
        bin()
            .current_dir(d.path())
            .args(["replay", "-", "-o", "input.log"])
            .stdin(fs::File::open(&input).unwrap()),
    )
    .fails_with(&["refusing to write input.log: it is the same file as the input standard input"]);
    // `beacon-dr replay input.log -o - >> input.log`
    let append = fs::OpenOptions::new().append(true).open(&input).unwrap();
    run_cmd(
        bin()
            .current_dir(d.path())
            .args(["replay", "input.log", "-o", "-"])
            .stdout(append),
    )
    .fails_with(&["refusing to write standard output: it is the same file as the input input.log"]);
    // the summary and the frames cannot share standard output
    run_in(d.path(), &["replay", "input.log", "-o", "-", "--json"])
        .fails_with(&["--json and -o - would both write to standard output"]);
    // the configuration is an input too
    write(&d.path().join("c.toml"), b"");
    let before_cfg = snapshot(d.path());
    run_in(
        d.path(),
        &["replay", "input.log", "-o", "c.toml", "--config", "c.toml"],
    )
    .fails_with(&["refusing to write c.toml: it is the same file as the input c.toml"]);
    assert_eq!(snapshot(d.path()), before_cfg);
    assert_eq!(&snapshot(d.path())[1..], &before[..], "input.log as it was");
}

#[test]
fn a_failed_replay_leaves_the_existing_output_as_it_was_and_no_partial_file() {
    let d = workdir(&[]);
    // an earlier output, which a replay may replace
    run_in(d.path(), &["replay", "input.log", "-o", "out.log"]).succeeds();
    write(&d.path().join("empty.log"), b"");
    let before = snapshot(d.path());
    run_in(d.path(), &["replay", "empty.log", "-o", "out.log"]).fails_with(&["empty.log is empty"]);
    assert_eq!(snapshot(d.path()), before);
    // a new output is not created either
    run_in(d.path(), &["replay", "empty.log", "-o", "new.log"]).fails_with(&["empty"]);
    assert_eq!(snapshot(d.path()), before);
}

#[test]
fn outputs_that_cannot_be_are_named_and_nothing_is_created() {
    let d = workdir(&[]);
    fs::create_dir(d.path().join("adir")).unwrap();
    write(&d.path().join("afile"), b"x");
    std::os::unix::fs::symlink("gone/nowhere.log", d.path().join("dangling.log")).unwrap();
    let before = snapshot(d.path());
    let cases: [(&str, &[&str]); 5] = [
        (
            "no/such/dir/out.log",
            &["the directory no/such/dir does not exist"],
        ),
        ("adir", &["cannot write adir: it is a directory"]),
        ("adir/", &["it is a directory"]),
        ("afile/out.log", &["afile is not a directory"]),
        (
            "dangling.log",
            &["symbolic link to gone/nowhere.log, which does not exist"],
        ),
    ];
    for (out, msg) in cases {
        run_in(d.path(), &["replay", "input.log", "-o", out]).fails_with(msg);
        assert_eq!(snapshot(d.path()), before, "{out}");
    }
    assert!(!d.path().join("no").exists());
}

#[test]
fn an_unwritable_directory_is_an_error_naming_it() {
    let d = workdir(&[]);
    let Some(ro) = unwritable_dir(d.path()) else {
        eprintln!("no unwritable directory here: skipped");
        return;
    };
    let out = ro.join("out.log");
    let before = snapshot(d.path());
    run_in(
        d.path(),
        &["replay", "input.log", "-o", out.to_str().unwrap()],
    )
    .fails_with(&["cannot create a file in", ro.to_str().unwrap()]);
    assert_eq!(snapshot(d.path()), before);
    assert!(!out.exists());
}

#[test]
fn a_replay_replaces_its_output_whole_through_a_link_keeping_its_mode() {
    let d = workdir(&[]);
    let real = d.path().join("real.log");
    write(&real, b"old\n");
    fs::set_permissions(&real, fs::Permissions::from_mode(0o640)).unwrap();
    std::os::unix::fs::symlink("real.log", d.path().join("link.log")).unwrap();
    // (not an output of ours: replaced because the user says so)
    run_in(
        d.path(),
        &["replay", "input.log", "-o", "link.log", "--force"],
    )
    .succeeds();
    assert_eq!(
        fs::read(&real).unwrap(),
        fs::read(drive().join("out.log")).unwrap()
    );
    assert!(
        fs::symlink_metadata(d.path().join("link.log"))
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert_eq!(
        fs::metadata(&real).unwrap().permissions().mode() & 0o777,
        0o640
    );
    assert_eq!(
        fs::read(d.path().join("input.log")).unwrap(),
        fs::read(drive().join("input.log")).unwrap()
    );
    no_temp_files(d.path());
    // a device is written in place, not replaced
    run_in(d.path(), &["replay", "input.log", "-o", "/dev/null"]).succeeds();
    use std::os::unix::fs::FileTypeExt;
    assert!(
        fs::metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device()
    );
}

#[test]
fn a_read_only_output_is_not_replaced() {
    let d = workdir(&[]);
    let out = d.path().join("out.log");
    write(&out, b"keep me\n");
    // (also as root, whom the permission bits do not bind: the user made it read-only)
    fs::set_permissions(&out, fs::Permissions::from_mode(0o444)).unwrap();
    let before = snapshot(d.path());
    run_in(d.path(), &["replay", "input.log", "-o", "out.log"])
        .fails_with(&["cannot write out.log: it is read-only"]);
    assert_eq!(snapshot(d.path()), before);
}

/// An output over an existing file replaces it only if the file is something these
/// commands write and can write again: a typo in `-o` must not cost a recorded drive or a
/// truth. `--force` replaces it anyway.
#[test]
fn an_output_never_replaces_a_recording_or_other_data_unless_forced() {
    let d = workdir(&["truth.csv"]);
    fs::copy(d.path().join("input.log"), d.path().join("other-drive.log")).unwrap();
    let before = snapshot(d.path());
    for (args, says) in [
        (
            vec!["replay", "input.log", "-o", "other-drive.log"],
            "refusing to replace other-drive.log: it holds a recorded drive",
        ),
        (
            vec!["replay", "input.log", "-o", "truth.csv"],
            "refusing to replace truth.csv: it holds a truth table, which",
        ),
        (
            vec!["replay", "input.log", "-o", "-", "--nmea", "truth.csv"],
            "refusing to replace truth.csv",
        ),
    ] {
        run_in(d.path(), &args).fails_with(&[says, "--force"]);
        assert_eq!(snapshot(d.path()), before, "{args:?}");
    }
    // the command's own earlier output is replaced: a second run needs no --force
    run_in(d.path(), &["replay", "input.log", "-o", "out.log"]).succeeds();
    let first = fs::read(d.path().join("out.log")).unwrap();
    run_in(d.path(), &["replay", "input.log", "-o", "out.log"]).succeeds();
    assert_eq!(fs::read(d.path().join("out.log")).unwrap(), first);
    // what looks like an output but this program did not write: the gateway's frames
    // recorded off the bus (`candump -l can0,300:7F8`), a picture; another command's kind
    // of output over a replay's (where files keep the mark: elsewhere the content decides)
    let marks = beacon_dr::outfile::marks_kept_in(d.path());
    if !marks {
        eprintln!(
            "skipped the marks' cases: {} keeps no user extended attributes",
            d.path().display()
        );
    }
    fs::write(d.path().join("recorded.log"), &first).unwrap();
    fs::write(d.path().join("photo.png"), b"\x89PNG\r\n\x1a\nphoto").unwrap();
    let before = snapshot(d.path());
    for (args, says) in [
        (
            vec!["replay", "input.log", "-o", "recorded.log"],
            "refusing to replace recorded.log: it holds CAN frames like the gateway's outputs that beacon-dr did not write (no beacon-dr mark",
        ),
        (
            vec![
                "evaluate",
                "--truth",
                "truth.csv",
                "out.log",
                "--plot",
                "photo.png",
            ],
            "refusing to replace photo.png: it holds a PNG or SVG picture with no beacon-dr mark",
        ),
        (
            vec!["replay", "input.log", "-o", "o2.log", "--nmea", "out.log"],
            "refusing to replace out.log: it holds a replay's output log, and this writes dead-reckoned NMEA",
        ),
    ] {
        if !marks && !says.contains("and this writes") {
            continue;
        }
        run_in(d.path(), &args).fails_with(&[says, "--force"]);
        assert_eq!(snapshot(d.path()), before, "{args:?}");
    }
    fs::write(d.path().join("notes.svg"), "my notes\n").unwrap();
    for (file, extra, not_ours) in [
        ("plot.svg", "--plot", "notes.svg"),
        ("track.geojson", "--geojson", "other-drive.log"),
    ] {
        let args = ["evaluate", "--truth", "truth.csv", "out.log", extra, file];
        run_in(d.path(), &args).succeeds();
        run_in(d.path(), &args).succeeds();
        let refused = format!("refusing to replace {not_ours}");
        let args = [
            "evaluate",
            "--truth",
            "truth.csv",
            "out.log",
            extra,
            not_ours,
        ];
        run_in(d.path(), &args).fails_with(&[&refused, "--force"]);
    }
    // --force: the user means it
    run_in(
        d.path(),
        &["replay", "input.log", "-o", "other-drive.log", "--force"],
    )
    .succeeds();
    assert_eq!(fs::read(d.path().join("other-drive.log")).unwrap(), first);
}

#[test]
fn simulate_writes_its_four_files_all_or_none() {
    let d = tempfile::tempdir().unwrap();
    write(&d.path().join("afile"), b"x");
    run_in(
        d.path(),
        &["simulate", "--scenario", "test-course", "--out", "afile"],
    )
    .fails_with(&["afile", "not a directory"]);
    if let Some(ro) = unwritable_dir(d.path()) {
        let target = ro.join("sim");
        let r = run_in(
            d.path(),
            &[
                "simulate",
                "--scenario",
                "test-course",
                "--out",
                target.to_str().unwrap(),
            ],
        );
        assert_eq!(r.code, Some(1), "{r:#?}");
        if ro.starts_with(d.path()) {
            assert_eq!(
                fs::read_dir(&ro).unwrap().count(),
                0,
                "nothing in {}",
                ro.display()
            );
        }
    }
    // an existing directory with --force: the old files are replaced, nothing else is left
    let out = d.path().join("sim");
    fs::create_dir(&out).unwrap();
    write(&out.join("truth.csv"), b"old");
    run_in(
        d.path(),
        &[
            "simulate",
            "--scenario",
            "test-course",
            "--out",
            "sim",
            "--force",
        ],
    )
    .succeeds();
    let names: Vec<String> = snapshot(&out).into_iter().map(|(n, _)| n).collect();
    assert_eq!(
        names,
        ["beacons.csv", "input.log", "scenario.json", "truth.csv"]
    );
    assert!(
        fs::read(out.join("truth.csv"))
            .unwrap()
            .starts_with(b"time_s,")
    );
}

#[test]
fn demo_out_refuses_a_scenario_directory_that_is_not_empty_unless_forced() {
    let d = tempfile::tempdir().unwrap();
    let demo = |extra: &[&str]| {
        let base = ["demo", "--scenario", "test-course", "--out", "runs"];
        run_in_with(d.path(), &base, extra)
    };
    demo(&[]).succeeds();
    let dir = d.path().join("runs/test-course");
    for f in ["input.log", "truth.csv", "output.log", "drive.svg"] {
        assert!(dir.join(f).is_file(), "{f} written");
    }
    // the user's notes beside the drive
    write(&dir.join("notes.txt"), b"lap 3 looked odd\n");
    let before = snapshot(&dir);
    // again: refused before any work, the directory untouched
    demo(&["--seed", "2"]).fails_with(&[
        "--out runs/test-course is not empty",
        "holds a drive",
        "--force",
    ]);
    assert_eq!(snapshot(&dir), before);
    // --force: the demo's files replaced, the notes left as they are
    demo(&["--seed", "2", "--force"]).succeeds();
    assert_ne!(
        fs::read(dir.join("truth.csv")).unwrap(),
        before.iter().find(|(n, _)| n == "truth.csv").unwrap().1
    );
    assert_eq!(
        fs::read(dir.join("notes.txt")).unwrap(),
        b"lap 3 looked odd\n"
    );
    // one file that cannot be replaced (read-only): --force writes none of the six, so
    // the directory never holds the log of one seed beside the replay of another
    let svg = dir.join("drive.svg");
    fs::set_permissions(&svg, fs::Permissions::from_mode(0o444)).unwrap();
    let before = snapshot(&dir);
    demo(&["--seed", "3", "--force"]).fails_with(&["drive.svg", "read-only"]);
    assert_eq!(snapshot(&dir), before);
    no_temp_files(&dir);
    fs::set_permissions(&svg, fs::Permissions::from_mode(0o644)).unwrap();
    // another scenario's directory is its own: no --force needed
    run_in(
        d.path(),
        &["demo", "--scenario", "loop-1800", "--out", "runs"],
    )
    .succeeds();
}

#[test]
fn simulate_refuses_a_directory_that_is_not_empty_unless_forced() {
    let d = tempfile::tempdir().unwrap();
    let sim = |extra: &[&str]| {
        let base = ["simulate", "--scenario", "test-course", "--out", "drive"];
        run_in_with(d.path(), &base, extra)
    };
    sim(&[]).succeeds();
    // a replay of that drive beside it
    write(
        &d.path().join("drive/out.log"),
        b"the replay of seed 3300\n",
    );
    let before = snapshot(&d.path().join("drive"));
    // another seed into the same directory: refused, the drive and its replay untouched
    sim(&["--seed", "2"]).fails_with(&[
        "--out drive is not empty",
        "out.log",
        "holds a drive",
        "--force",
    ]);
    assert_eq!(snapshot(&d.path().join("drive")), before);
    // any file makes it not empty
    fs::create_dir(d.path().join("notes")).unwrap();
    write(&d.path().join("notes/todo.txt"), b"x");
    run_in(
        d.path(),
        &["simulate", "--scenario", "test-course", "--out", "notes"],
    )
    .fails_with(&["--out notes is not empty (todo.txt)", "--force"]);
    // --force: the drive's four files replaced, other files left as they are
    sim(&["--seed", "2", "--force"]).succeeds();
    assert_ne!(
        fs::read(d.path().join("drive/truth.csv")).unwrap(),
        before.iter().find(|(n, _)| n == "truth.csv").unwrap().1
    );
    assert_eq!(
        fs::read(d.path().join("drive/out.log")).unwrap(),
        b"the replay of seed 3300\n"
    );
    // an empty directory needs no --force
    fs::create_dir(d.path().join("empty")).unwrap();
    run_in(
        d.path(),
        &["simulate", "--scenario", "test-course", "--out", "empty"],
    )
    .succeeds();
}

#[test]
fn evaluate_refuses_an_optional_output_that_is_an_input_or_both_on_one_file() {
    let d = workdir(&["truth.csv", "beacons.csv", "out.log"]);
    let before = snapshot(d.path());
    for (flag, target) in [
        ("--plot", "truth.csv"),
        ("--geojson", "out.log"),
        ("--geojson", "beacons.csv"),
    ] {
        run_in(
            d.path(),
            &["evaluate", "--truth", "truth.csv", "out.log", flag, target],
        )
        .fails_with(&[
            "refusing to write",
            target,
            "it is the same file as the input",
        ]);
    }
    run_in(
        d.path(),
        &[
            "evaluate",
            "--truth",
            "truth.csv",
            "out.log",
            "--plot",
            "a.svg",
            "--geojson",
            "./a.svg",
        ],
    )
    .fails_with(&["refusing to write a.svg and ./a.svg: they are the same file"]);
    assert_eq!(snapshot(d.path()), before);
}

// ---------------------------------------------------------------------------------------
// 2. Fail loudly on input that cannot be used

#[test]
fn replay_fails_on_an_empty_file_a_binary_file_and_a_directory() {
    let d = tempfile::tempdir().unwrap();
    write(&d.path().join("empty.log"), b"");
    fs::copy("/bin/ls", d.path().join("ls")).unwrap();
    fs::create_dir(d.path().join("adir")).unwrap();
    let before = snapshot(d.path());
    run_in(d.path(), &["replay", "empty.log", "-o", "o.log"]).fails_with(&["empty.log is empty"]);
    let r = run_in(d.path(), &["replay", "ls", "-o", "o.log"]);
    r.fails_with(&["no CAN frame could be read from ls", "candump -l"]);
    assert!(
        !r.stderr.contains("WARN"),
        "one message, no warnings before it: {}",
        r.stderr
    );
    run_in(d.path(), &["replay", "adir", "-o", "o.log"]).fails_with(&["adir is a directory"]);
    run_in(d.path(), &["replay", "missing.log", "-o", "o.log"])
        .fails_with(&["cannot open missing.log", "No such file"]);
    assert_eq!(snapshot(d.path()), before);
}

/// The drive's log in plain `candump` format: `  can0  121   [8]  85 61 ...`, with the
/// timestamp column of `-ta` when given.
fn plain(lines: usize, timestamps: bool) -> String {
    let text = fs::read_to_string(drive().join("input.log")).unwrap();
    let mut out = String::new();
    for l in text.lines().take(lines) {
        let mut f = l.split_whitespace();
        let (t, iface, frame) = (f.next().unwrap(), f.next().unwrap(), f.next().unwrap());
        let (id, data) = frame.split_once('#').unwrap();
        let bytes: Vec<&str> = (0..data.len())
            .step_by(2)
            .map(|i| &data[i..i + 2])
            .collect();
        if timestamps {
            out += &format!("{t}  ");
        }
        out += &format!("  {iface}  {id}   [{}]  {}\n", bytes.len(), bytes.join(" "));
    }
    out
}

#[test]
fn plain_candump_without_timestamps_is_named_with_the_fix() {
    let d = tempfile::tempdir().unwrap();
    write(&d.path().join("plain.log"), plain(500, false).as_bytes());
    let r = run_in(d.path(), &["replay", "plain.log", "-o", "o.log"]);
    r.fails_with(&[
        "plain.log is plain `candump` output without timestamps",
        "candump -l",
    ]);
    assert!(!d.path().join("o.log").exists());
}

#[test]
fn plain_candump_with_timestamps_replays_like_the_log() {
    let d = workdir(&[]);
    write(
        &d.path().join("plain.log"),
        plain(usize::MAX, true).as_bytes(),
    );
    let r = run_in(d.path(), &["replay", "plain.log", "-o", "plain-out.log"]);
    r.succeeds();
    assert!(
        r.stderr.contains("plain `candump` format with timestamps"),
        "{}",
        r.stderr
    );
    assert_eq!(
        fs::read(d.path().join("plain-out.log")).unwrap(),
        fs::read(drive().join("out.log")).unwrap()
    );
    // `candump -td` (deltas): the stamps go back every other line
    let deltas: String = plain(2000, true)
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let rest = &l[l.find(')').unwrap() + 1..];
            format!(
                "(000.{:06}){rest}\n",
                if i % 2 == 0 { 10_000 } else { 1_000 }
            )
        })
        .collect();
    write(&d.path().join("delta.log"), deltas.as_bytes());
    run_in(d.path(), &["replay", "delta.log", "-o", "o.log"])
        .fails_with(&["`candump -td` (delta) timestamps?", "candump -l"]);
    assert!(!d.path().join("o.log").exists());
}

#[test]
fn too_many_bad_lines_fail_the_replay_and_the_message_says_how_to_override() {
    let d = tempfile::tempdir().unwrap();
    let good = fs::read_to_string(drive().join("input.log")).unwrap();
    let mut text = String::new();
    for (i, l) in good.lines().take(3000).enumerate() {
        text += l;
        text += "\n";
        if i % 60 == 0 {
            text += "garbage that is not a frame\n"; // 50 of 3050 lines: 1.6 %
        }
    }
    write(&d.path().join("bad.log"), text.as_bytes());
    let r = run_in(d.path(), &["replay", "bad.log", "-o", "o.log"]);
    r.fails_with(&[
        "50 of 3050 lines of bad.log (1.6 %)",
        "--max-bad-lines-ratio 0.01",
        "pass --max-bad-lines-ratio 1",
    ]);
    assert!(!d.path().join("o.log").exists());
    let r = run_in(
        d.path(),
        &[
            "replay",
            "bad.log",
            "-o",
            "o.log",
            "--max-bad-lines-ratio",
            "1",
        ],
    );
    r.succeeds();
    // rate-limited: ten lines, then the rest as one count
    let warned = r
        .stderr
        .lines()
        .filter(|l| l.contains("expected `(` and a timestamp"))
        .count();
    assert_eq!(warned, 11, "{}", r.stderr);
    assert!(
        r.stderr
            .contains("40 more lines like this (expected `(` and a timestamp; the last: line"),
        "{}",
        r.stderr
    );
    for bad in ["2", "nan", "-0.5"] {
        let r = run_in(
            d.path(),
            &[
                "replay",
                "bad.log",
                "-o",
                "o.log",
                "--max-bad-lines-ratio",
                bad,
            ],
        );
        assert_eq!(r.code, Some(2), "the command line refuses it: {r:#?}");
        assert!(
            r.stderr.contains("not a ratio between 0 and 1"),
            "{}",
            r.stderr
        );
    }
}

#[test]
fn a_truncated_last_line_crlf_nul_bytes_and_a_gigantic_line_are_survived() {
    let d = tempfile::tempdir().unwrap();
    let good = fs::read(drive().join("input.log")).unwrap();
    let expected = fs::read(drive().join("out.log")).unwrap();
    // CRLF: the same frames
    let crlf: Vec<u8> = good
        .split(|b| *b == b'\n')
        .filter(|l| !l.is_empty())
        .flat_map(|l| [l, b"\r\n"].concat())
        .collect();
    write(&d.path().join("crlf.log"), &crlf);
    run_in(d.path(), &["replay", "crlf.log", "-o", "o.log"]).succeeds();
    assert_eq!(fs::read(d.path().join("o.log")).unwrap(), expected);
    // a log cut off in the middle of its last line: one bad line is allowed
    write(&d.path().join("cut.log"), &good[..good.len() - 7]);
    let r = run_in(d.path(), &["replay", "cut.log", "-o", "o.log"]);
    r.succeeds();
    // NUL bytes and a 10 MB line without a newline: bad lines, memory bounded
    let mut hostile = good.clone();
    hostile.extend_from_slice(b"(1.0) can0 121#\0\0\0\0\n\0\0\0\0\0\n");
    hostile.extend(std::iter::repeat_n(b'7', 10 << 20));
    write(&d.path().join("hostile.log"), &hostile);
    let r = run_in(d.path(), &["replay", "hostile.log", "-o", "o.log"]);
    r.succeeds();
    assert!(r.stderr.contains("line too long"), "{}", r.stderr);
    no_temp_files(d.path());
}

// ---------------------------------------------------------------------------------------
// 3. The configuration

#[test]
fn a_bad_configuration_names_the_file_the_key_the_value_and_the_range() {
    let d = workdir(&[]);
    let cases: [(&str, &[&str]); 7] = [
        (
            "[beacons]\ngate_probability = nan\n",
            &[
                "bad.toml:2: [beacons] gate_probability = NaN: allowed a number >= 0.5 and <= 0.999999999",
            ],
        ),
        (
            "[beacons]\ngate_probability = -3\n",
            &["[beacons] gate_probability = -3"],
        ),
        (
            "[beacons]\nfix_lateral_sigma_m = inf\n",
            &["[beacons] fix_lateral_sigma_m = inf: allowed a number > 0"],
        ),
        (
            "[vehicle]\ndistance_per_pulse_m = -0.0\n",
            &["[vehicle] distance_per_pulse_m = -0: allowed a number >= 0.00001"],
        ),
        (
            "[beacons]\norigin_latitude_deg = 200.0\norigin_longitude_deg = 900.0\n",
            &[
                "[beacons] origin_latitude_deg = 200",
                "[beacons] origin_longitude_deg = 900",
            ],
        ),
        (
            "[gyro]\nzero_pint_mv = 2500.0\n",
            &["bad.toml:2: [gyro] zero_pint_mv: unknown field `zero_pint_mv`"],
        ),
        (
            "[stop]\nsettling_time_s = \"half a second\"\n",
            &["bad.toml:2: [stop] settling_time_s: invalid type: string"],
        ),
    ];
    for (text, parts) in cases {
        write(&d.path().join("bad.toml"), text.as_bytes());
        let before = snapshot(d.path());
        let r = run_in(
            d.path(),
            &["replay", "input.log", "-o", "o.log", "--config", "bad.toml"],
        );
        assert!(
            r.stderr
                .starts_with("error: invalid configuration bad.toml"),
            "{}",
            r.stderr
        );
        if parts.len() > 1 {
            // several problems: all of them, one per line under the error
            assert_eq!(r.code, Some(1), "{r:#?}");
            for p in parts {
                assert!(r.stderr.contains(p), "{p} in {}", r.stderr);
            }
            r.no_panic();
        } else {
            r.fails_with(parts);
        }
        assert_eq!(snapshot(d.path()), before, "{text}");
    }
    // the service checks it too, before anything else (and its own [gateway] keys)
    write(
        &d.path().join("bad.toml"),
        b"[beacons]\ngate_probability = nan\n[gateway]\npersist_interval_s = 99999999999\n",
    );
    let r = run_in(
        d.path(),
        &["run", "--can", "nonexistent0", "--config", "bad.toml"],
    );
    assert_eq!(r.code, Some(1), "{r:#?}");
    assert!(
        r.stderr.contains("[beacons] gate_probability = NaN"),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr
            .contains("[gateway] persist_interval_s = 99999999999"),
        "{}",
        r.stderr
    );
}

// ---------------------------------------------------------------------------------------
// 5. One message per error; closed pipes

#[test]
fn an_error_is_one_line_without_a_backtrace_unless_asked_for() {
    let d = tempfile::tempdir().unwrap();
    let r = run_cmd(
        bin()
            .current_dir(d.path())
            .env("RUST_BACKTRACE", "1")
            .args(["replay", "missing.log", "-o", "o.log"]),
    );
    r.fails_with(&["cannot open missing.log: No such file or directory"]);
    assert_eq!(r.stderr.lines().count(), 1, "{}", r.stderr);
    write(&d.path().join("c.toml"), b"[stop]\nsettling_time_s = nan\n");
    let r = run_cmd(
        bin()
            .current_dir(d.path())
            .env("RUST_BACKTRACE", "full")
            .args(["demo", "--config", "c.toml"]),
    );
    r.fails_with(&["c.toml"]);
    assert_eq!(
        r.stderr.matches("c.toml").count(),
        1,
        "the cause once: {}",
        r.stderr
    );
    assert_eq!(
        r.stderr.matches("settling_time_s").count(),
        1,
        "{}",
        r.stderr
    );
    let r = run_in(
        d.path(),
        &["replay", "missing.log", "-o", "o.log", "--backtrace"],
    );
    assert_eq!(r.code, Some(1));
    assert!(r.stderr.contains("backtrace:"), "{}", r.stderr);
}

#[test]
fn rust_log_chooses_the_lines_and_one_it_cannot_read_is_named() {
    let d = workdir(&["input.log"]);
    let replay = |log: &str| {
        run_cmd(bin().current_dir(d.path()).env("RUST_LOG", log).args([
            "replay",
            "input.log",
            "-o",
            "o.log",
            "--force",
        ]))
    };
    let debug = replay("beacon_dr=debug");
    assert_eq!(debug.code, Some(0), "{}", debug.stderr);
    assert!(
        debug.stderr.contains("bias observed at a stop"),
        "the engine's debug lines: {}",
        debug.stderr
    );
    let quiet = replay("warn,beacon_dr=warn");
    assert_eq!(quiet.code, Some(0), "{}", quiet.stderr);
    assert!(!quiet.stderr.contains("DEBUG"), "{}", quiet.stderr);
    let bad = replay("beacon_dr=loud");
    assert_eq!(bad.code, Some(0), "{}", bad.stderr);
    assert!(
        bad.stderr.contains("RUST_LOG: \"beacon_dr=loud\"")
            && bad.stderr.contains("logging at info"),
        "{}",
        bad.stderr
    );
    assert!(!bad.stderr.contains("DEBUG"), "{}", bad.stderr);
}

/// A pipe whose reading end is closed: every write to it fails with EPIPE.
fn closed_pipe() -> std::io::PipeWriter {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    writer
}

#[test]
fn a_closed_standard_output_ends_the_command_quietly() {
    let d = workdir(&[]);
    for args in [
        &["simulate", "--list"][..],
        &["replay", "input.log", "-o", "-"][..],
        &["replay", "input.log", "-o", "o.log", "--json"][..],
        &["plan-spacing"][..],
    ] {
        let r = run_cmd(bin().current_dir(d.path()).args(args).stdout(closed_pipe()));
        assert!(matches!(r.code, Some(0 | 141)), "{args:?}: {r:#?}");
        assert!(!r.stderr.contains("error"), "{args:?}: {}", r.stderr);
        r.no_panic();
    }
    no_temp_files(d.path());
}

#[test]
fn a_closed_standard_error_does_not_stop_the_work() {
    let d = workdir(&[]);
    let mut text = fs::read(d.path().join("input.log")).unwrap();
    text.extend_from_slice(b"garbage\n".repeat(20).as_slice());
    write(&d.path().join("warns.log"), &text);
    let r = run_cmd(
        bin()
            .current_dir(d.path())
            .args([
                "replay",
                "warns.log",
                "-o",
                "o.log",
                "--max-bad-lines-ratio",
                "1",
            ])
            .stderr(closed_pipe()),
    );
    assert_eq!(r.code, Some(0), "{r:#?}");
    assert!(fs::metadata(d.path().join("o.log")).unwrap().len() > 0);
    no_temp_files(d.path());
}

// ---------------------------------------------------------------------------------------
// 6. evaluate

#[test]
fn evaluate_given_the_input_log_says_so() {
    let d = workdir(&["truth.csv"]);
    run_in(d.path(), &["evaluate", "--truth", "truth.csv", "input.log"])
        .fails_with(&["this log has no DR_POSITION frames (is it the gateway's input?"]);
    // the log given as the truth: its first line is not the header (shown shortened)
    let r = run_in(d.path(), &["evaluate", "--truth", "input.log", "truth.csv"]);
    r.fails_with(&["input.log: header is `(", "expected `time_s,east_m,"]);
    assert!(r.stderr.len() < 400, "{}", r.stderr);
}

#[test]
fn evaluate_refuses_the_truth_of_another_drive_naming_both_spans() {
    let d = workdir(&["other-truth.csv", "out.log"]);
    let r = run_in(
        d.path(),
        &["evaluate", "--truth", "other-truth.csv", "out.log"],
    );
    r.fails_with(&[
        "the truth covers",
        "and the outputs",
        "less than half",
        "another drive",
    ]);
    assert!(r.stdout.is_empty());
}

#[test]
fn evaluate_prints_the_report_before_an_optional_file_that_fails_to_be_written() {
    let d = workdir(&["truth.csv", "beacons.csv", "out.log"]);
    // only writing shows a full disk: the report first, which the failure does not hide
    let r = run_in(
        d.path(),
        &[
            "evaluate",
            "--truth",
            "truth.csv",
            "out.log",
            "--plot",
            "p.svg",
            "--geojson",
            "/dev/full",
        ],
    );
    r.fails_with(&["cannot write /dev/full", "No space left on device"]);
    assert!(r.stdout.contains("ErrorRadius: coverage"), "{}", r.stdout);
    assert!(
        fs::read_to_string(d.path().join("p.svg"))
            .unwrap()
            .contains("<svg")
    );
    no_temp_files(d.path());
}

#[test]
fn evaluate_refuses_a_plot_or_geojson_it_cannot_write_before_evaluating() {
    let d = workdir(&["truth.csv", "beacons.csv", "out.log"]);
    let before = snapshot(d.path());
    let evaluate = |extra: &[&str]| {
        run_in_with(
            d.path(),
            &["evaluate", "--truth", "truth.csv", "out.log"],
            extra,
        )
    };
    for (extra, parts) in [
        (
            &["--plot", "x.jpg"][..],
            &["cannot draw x.jpg", "unknown plot format", ".svg or .png"][..],
        ),
        (
            &["--plot", "x.pdf", "--geojson", "no/such/d.json"][..],
            &["unknown plot format"][..],
        ),
        (
            &["--plot", "/nonexistent/x.png"][..],
            &["cannot write /nonexistent/x.png: the directory /nonexistent does not exist"][..],
        ),
        (
            &["--geojson", "no/such/d.json"][..],
            &["cannot write no/such/d.json: the directory no/such does not exist"][..],
        ),
        (
            &["--geojson", "-"][..],
            &["`-` (standard output) is not possible for this output"][..],
        ),
    ] {
        let r = evaluate(extra);
        r.fails_with(parts);
        assert!(r.stdout.is_empty(), "no report before the error: {extra:?}");
    }
    assert_eq!(snapshot(d.path()), before);
}

// ---------------------------------------------------------------------------------------
// 7. demo

#[test]
fn demo_lists_the_scenarios_for_an_unknown_one() {
    let r = run_cmd(bin().args(["demo", "--scenario", "test-course", "--scenario", "bogus"]));
    r.fails_with(&[
        "unknown scenario `bogus`",
        "test-course, loop-1800, three-beacons, long-drive",
    ]);
    let r = run_cmd(bin().args(["simulate", "--scenario", "bogus", "--out", "/nonexistent"]));
    r.fails_with(&["unknown scenario `bogus`", "long-drive"]);
}

#[test]
fn demo_over_seeds_prints_a_dash_where_there_is_no_value() {
    // test-course has one beacon: the heading is never aligned, there is no Mode-3 RMS
    let r = run_cmd(bin().args(["demo", "--scenario", "test-course", "--seeds", "1"]));
    r.succeeds();
    assert!(!r.stdout.contains("NaN"), "{}", r.stdout);
    let row = r
        .stdout
        .lines()
        .find(|l| l.starts_with("test-course"))
        .unwrap();
    assert!(row.trim_end().ends_with(" -"), "{row}");
    // no drive has a Mode >= 2 output, so no radius/error ratio: "rad/err<=3" is "-", not 0/1
    // (the cells: scenario, drives, within paper "1/1 (2.6)", median m, max m, cover %,
    // rad/err, if cons., NEES %, cover>=95, rad/err<=3, hdg3 deg)
    let cells: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cells.len(), 13, "{row}");
    assert_eq!(cells[7], "-", "rad/err: {row}");
    assert_eq!(cells[8], "-", "if cons.: {row}");
    assert_eq!(cells[10], "1/1", "cover>=95: {row}");
    assert_eq!(cells[11], "-", "rad/err<=3: {row}");
}

// ---------------------------------------------------------------------------------------
// 8. A new user's first hour: every command as strict as `run`, honest about what it did

// a `[vehicle_bus]` mapping of a car whose frames the simulated drive does not carry:
// car_common::{CAR_DBC, CAR_TOML}

#[test]
fn beacons_add_refuses_the_truth_of_another_drive_and_writes_nothing() {
    let d = workdir(&["truth.csv", "other-truth.csv"]);
    let before = snapshot(d.path());
    let add = |truth: &str| {
        run_in(
            d.path(),
            &[
                "beacons",
                "add",
                "--truth",
                truth,
                "--every",
                "200",
                "--interface",
                "can1",
                "--sites",
                "sites.csv",
                "input.log",
                "-o",
                "with-beacons.log",
            ],
        )
    };
    // the same message as evaluate's
    add("other-truth.csv").fails_with(&[
        "cannot add beacons from other-truth.csv to input.log",
        "the truth covers",
        "and the log input.log",
        "they overlap 0.0 s",
        "is it the truth of another drive?",
    ]);
    assert_eq!(snapshot(d.path()), before);
    // its own truth: the units are merged
    add("truth.csv").succeeds();
    assert!(d.path().join("with-beacons.log").exists());
    assert!(d.path().join("sites.csv").exists());
}

#[test]
fn beacons_add_places_no_unit_beyond_the_logs_end() {
    // the first two thirds of the drive's log with the whole drive's truth: every merged
    // unit passes while the log runs, and the units are those of the full log up to there
    let d = workdir(&["truth.csv"]);
    let log = fs::read_to_string(d.path().join("input.log")).unwrap();
    let lines: Vec<&str> = log.lines().collect();
    let cut = lines[..lines.len() * 2 / 3].join("\n") + "\n";
    write(&d.path().join("short.log"), cut.as_bytes());
    let add = |input: &str, out: &str, sites: &str| {
        run_in(
            d.path(),
            &[
                "beacons",
                "add",
                "--truth",
                "truth.csv",
                "--every",
                "100",
                "--interface",
                "can1",
                "--sites",
                sites,
                input,
                "-o",
                out,
            ],
        )
    };
    add("input.log", "full.log", "full.csv").succeeds();
    let short = add("short.log", "short-beacons.log", "short.csv");
    short.succeeds();
    // the units past the log's end are said
    assert!(
        short.stderr.contains("not placed: the units at ")
            && short
                .stderr
                .contains(" m of the truth pass outside the log's time span"),
        "{}",
        short.stderr
    );
    let stamp = |l: &str| -> f64 { l[1..l.find(')').unwrap()].parse().unwrap() };
    let log_end = stamp(lines[lines.len() * 2 / 3 - 1]);
    let merged = fs::read_to_string(d.path().join("short-beacons.log")).unwrap();
    let beacon_stamps: Vec<f64> = merged
        .lines()
        .filter(|l| l.contains(" can1 "))
        .map(stamp)
        .collect();
    assert!(!beacon_stamps.is_empty());
    assert!(
        beacon_stamps.iter().all(|&t| t <= log_end),
        "a beacon frame after the log's end ({log_end})"
    );
    let units = |f: &str| {
        fs::read_to_string(d.path().join(f))
            .unwrap()
            .lines()
            .count()
    };
    assert!(
        units("short.csv") < units("full.csv"),
        "{} units on the short log, {} on the full one",
        units("short.csv"),
        units("full.csv")
    );
}

#[test]
fn beacons_add_refuses_ids_the_log_already_has() {
    // adding units to a log that already has them (an earlier `beacons add`) would put two
    // units of one id at two places: refused, nothing written, with the --first-id to use
    let d = workdir(&["truth.csv"]);
    let add = |input: &str, out: &str, iface: &str, extra: &[&str]| {
        let base = [
            "beacons",
            "add",
            "--truth",
            "truth.csv",
            "--every",
            "300",
            "--interface",
            iface,
            input,
            "-o",
            out,
        ];
        run_in_with(d.path(), &base, extra)
    };
    add("input.log", "once.log", "can1", &[]).succeeds();
    let before = snapshot(d.path());
    add("once.log", "twice.log", "can1", &[]).fails_with(&[
        "once.log already has beacon units 1..=",
        "on can1",
        "--first-id",
    ]);
    assert_eq!(snapshot(d.path()), before);
    let units = fs::read_to_string(d.path().join("once.log"))
        .unwrap()
        .lines()
        .filter(|l| l.contains(" can1 131#"))
        .count();
    let next = (units + 1).to_string();
    add("once.log", "twice.log", "can1", &["--first-id", &next]).succeeds();
    // on another interface the ids are another receiver's
    add("once.log", "other.log", "can2", &[]).succeeds();
}

#[test]
fn commands_that_read_files_say_so_when_given_standard_input() {
    let d = workdir(&["truth.csv"]);
    for args in [
        &["evaluate", "--truth", "truth.csv", "-"][..],
        &["evaluate", "--truth", "-", "input.log"][..],
        &[
            "beacons",
            "add",
            "--truth",
            "truth.csv",
            "--every",
            "200",
            "--interface",
            "can1",
            "-",
            "-o",
            "x.log",
        ][..],
    ] {
        run_in(d.path(), args).fails_with(&["`-`", "not standard input", "only `replay`"]);
    }
}

#[test]
fn beacons_add_survives_a_closed_standard_error() {
    // `beacons add ... 2>&1 | (sleep 0.01; true)`: the table is lost, not the work
    let d = workdir(&["truth.csv"]);
    let r = run_cmd(
        bin()
            .current_dir(d.path())
            .args([
                "beacons",
                "add",
                "--truth",
                "truth.csv",
                "--every",
                "200",
                "--interface",
                "can1",
                "input.log",
                "-o",
                "with-beacons.log",
            ])
            .stderr(closed_pipe()),
    );
    assert_eq!(r.code, Some(0), "{r:#?}");
    assert!(
        fs::metadata(d.path().join("with-beacons.log"))
            .unwrap()
            .len()
            > 0
    );
    no_temp_files(d.path());
}

#[test]
fn every_command_with_a_config_checks_gateway_and_nmea_as_run_does() {
    let d = workdir(&[]);
    write(&d.path().join("car.dbc"), CAR_DBC.as_bytes());
    for (section, key) in [
        (
            "[gateway]\nstate_dirr = \"/tmp\"\n",
            "[gateway] state_dirr: unknown field",
        ),
        (
            "[nmea]\nlisten = \"notanaddr\"\n",
            "[nmea] listen = \"notanaddr\": allowed an IP address and port",
        ),
        (
            "[gateway]\npersist_interval_s = 99999999999\n",
            "[gateway] persist_interval_s = 99999999999",
        ),
        // a number the key's type cannot hold, told with the key's range
        (
            "[gateway]\npersist_interval_s = -1\n",
            "[gateway] persist_interval_s = -1: allowed a whole number >= 0 and <= 604800",
        ),
        (
            "[nmea]\nmax_clients = 2.5\n",
            "[nmea] max_clients = 2.5: allowed a whole number >= 1 and <= 1024",
        ),
    ] {
        write(
            &d.path().join("bad.toml"),
            format!("{CAR_TOML}{section}").as_bytes(),
        );
        let before = snapshot(d.path());
        for args in [
            &["run", "--can", "nonexistent0", "--config", "bad.toml"][..],
            &["replay", "input.log", "-o", "o.log", "--config", "bad.toml"][..],
            &["demo", "--config", "bad.toml"][..],
            &["vehicle", "check", "--config", "bad.toml", "input.log"][..],
        ] {
            let r = run_in(d.path(), args);
            r.fails_with(&["invalid configuration bad.toml", key]);
            assert!(r.stdout.is_empty(), "{args:?}: {}", r.stdout);
            // the cause once, no doubled prefix
            assert!(
                !r.stderr.contains("loading the configuration"),
                "{}",
                r.stderr
            );
            assert_eq!(
                r.stderr.matches("invalid configuration").count(),
                1,
                "{}",
                r.stderr
            );
        }
        assert_eq!(snapshot(d.path()), before, "{section}");
    }
}

#[test]
fn vehicle_check_fails_with_status_3_when_a_verdict_is_check_and_shows_no_nan() {
    let d = workdir(&[]);
    write(&d.path().join("car.dbc"), CAR_DBC.as_bytes());
    write(&d.path().join("car.toml"), CAR_TOML.as_bytes());
    // the simulated drive carries the contract's frames, not this car's ids
    let r = run_in(
        d.path(),
        &["vehicle", "check", "--config", "car.toml", "input.log"],
    );
    assert_eq!(r.code, Some(3), "{r:#?}");
    r.no_panic();
    assert!(
        r.stdout
            .contains("[check] yaw rate KINEMATICS.YAW_RATE: no frame"),
        "{}",
        r.stdout
    );
    assert!(!r.stdout.contains("NaN"), "{}", r.stdout);
    let yaw = r
        .stdout
        .lines()
        .find(|l| l.starts_with("yaw rate"))
        .unwrap();
    assert_eq!(
        yaw.split_whitespace().collect::<Vec<_>>(),
        [
            "yaw",
            "rate",
            "KINEMATICS.YAW_RATE",
            "(0x024)",
            "0",
            "-",
            "-",
            "-",
            "-",
            "deg/s"
        ],
        "{yaw}"
    );
    assert!(
        r.stderr.contains("error: 2 of 7 verdicts are `check`"),
        "{}",
        r.stderr
    );
    // the status is documented
    let help = run_cmd(bin().args(["vehicle", "check", "--help"]));
    help.succeeds();
    assert!(help.stdout.contains("Exit status"), "{}", help.stdout);
    assert!(
        help.stdout.contains("3 (EXIT_CHECK) when one is"),
        "{}",
        help.stdout
    );
}

/// Unreadable lines are counted as replay counts them: one (a log cut off mid-line) is
/// allowed, more than 1 % is a damaged log and a verdict to check.
#[test]
fn vehicle_check_counts_unreadable_lines_and_a_damaged_log_is_a_check() {
    let d = workdir(&[]);
    write(&d.path().join("car.dbc"), CAR_DBC.as_bytes());
    write(&d.path().join("car.toml"), CAR_TOML.as_bytes());
    let log = fs::read_to_string(d.path().join("input.log")).unwrap();
    let garbled: String = log
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i % 10 == 0 {
                "garbage line\n".to_string()
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    write(&d.path().join("garbled.log"), garbled.as_bytes());
    let r = run_in(
        d.path(),
        &["vehicle", "check", "--config", "car.toml", "garbled.log"],
    );
    assert_eq!(r.code, Some(3), "{r:#?}");
    assert!(
        r.stdout.contains("[check] unreadable lines:") && r.stdout.contains("damaged or mixed log"),
        "{}",
        r.stdout
    );
    // the whole log: no such verdict
    let r = run_in(
        d.path(),
        &["vehicle", "check", "--config", "car.toml", "input.log"],
    );
    assert!(!r.stdout.contains("unreadable lines"), "{}", r.stdout);
}

/// A negative number is a value for its flag, judged by the flag's own check (clap would
/// take `-5` for an unknown option and advise `-- -5`, which does not work).
#[test]
fn a_negative_number_reaches_its_flags_check() {
    let d = workdir(&["truth.csv"]);
    run_in(
        d.path(),
        &[
            "beacons",
            "add",
            "--truth",
            "truth.csv",
            "--every",
            "-5",
            "--interface",
            "can1",
            "input.log",
            "-o",
            "b.log",
        ],
    )
    .fails_with(&[
        "--every must be at least the communication area's 30 m",
        "got -5",
    ]);
    run_in(d.path(), &["plan-spacing", "--lateral-m", "-1"])
        .fails_with(&["--lateral-m must be a finite number >= 0"]);
}

#[test]
fn replay_refuses_an_interface_name_no_bus_can_have() {
    let d = workdir(&[]);
    let r = run_in(
        d.path(),
        &["replay", "input.log", "-o", "o.log", "--iface", "a b"],
    );
    assert_eq!(r.code, Some(2), "{r:#?}");
    assert!(
        r.stderr.contains("not a network interface name"),
        "{}",
        r.stderr
    );
    assert!(!d.path().join("o.log").exists());
}

/// The receiver's frames on another bus than `[beacon_bus] interface`: no fix, and a warning
/// that names the cause (not only counts in the summary).
#[test]
fn replay_warns_when_the_beacon_frames_come_on_another_bus_than_configured() {
    let d = workdir(&["truth.csv"]);
    write(
        &d.path().join("b.toml"),
        b"[beacon_bus]\ninterface = \"can1\"\n",
    );
    let r = run_in(
        d.path(),
        &["replay", "--config", "b.toml", "input.log", "-o", "o.log"],
    );
    r.succeeds();
    // (can0 is unused with the beacon bus elsewhere: no motion input either, said apart)
    let warning = r
        .stderr
        .lines()
        .find(|l| l.contains("WARN") && l.contains("no fix"))
        .unwrap_or_else(|| panic!("a warning: {}", r.stderr));
    for part in [
        "input.log: no fix: ",
        "beacon frames (BEACON_INFO 0x130, BEACON_PASSAGE 0x131, their CRC right) arrived on an interface that is not the beacon bus",
        "Set `[beacon_bus] interface` to the receiver's bus",
    ] {
        assert!(warning.contains(part), "`{part}` in {warning}");
    }
    // evaluate says the gateway never had a position, not that this is no output of it
    run_in(d.path(), &["evaluate", "--truth", "truth.csv", "o.log"]).fails_with(&[
        "the gateway had no position in this output (",
        "DR_STATUS frames, none with a DR_POSITION): no beacon fix was made",
    ]);
    // where they come on the beacon bus, nothing is said
    let r = run_in(d.path(), &["replay", "input.log", "-o", "o2.log"]);
    r.succeeds();
    assert!(!r.stderr.contains("WARN"), "{}", r.stderr);
    // a capture that filtered DR_POSITION (0x300) out of a gateway that had a position
    without_id(
        &d.path().join("o2.log"),
        "300",
        &d.path().join("filtered.log"),
    );
    run_in(d.path(), &["evaluate", "--truth", "truth.csv", "filtered.log"]).fails_with(&[
        "this log has no DR_POSITION frames, but ",
        "DR_STATUS frames say the gateway had a position (Mode >= 1): were they filtered out of the capture",
        "Capture DR_POSITION (0x300) too",
    ]);
}

/// Writes the candump log `from` to `to` without the frames of can0 id `id` (hex; a
/// capture with an id filter), which it must have had.
fn without_id(from: &Path, id: &str, to: &Path) {
    let log = fs::read_to_string(from).unwrap();
    let kept: String = log
        .lines()
        .filter(|l| !l.contains(&format!(" can0 {id}#")))
        .map(|l| format!("{l}\n"))
        .collect();
    assert!(
        kept.len() < log.len(),
        "{} has frames of {id}",
        from.display()
    );
    write(to, kept.as_bytes());
}

/// Distance without any yaw rate (the gyro's frames missing from the log): said, not only
/// counted; and the radius of a heading that never turned grows as if it could have.
#[test]
fn replay_warns_when_no_yaw_rate_arrived() {
    let d = workdir(&["truth.csv"]);
    without_id(
        &d.path().join("input.log"),
        "121",
        &d.path().join("no-gyro.log"),
    );
    let r = run_in(d.path(), &["replay", "no-gyro.log", "-o", "o.log"]);
    r.succeeds();
    assert!(
        r.stderr.contains("WARN") && r.stderr.contains("no yaw-rate input arrived ("),
        "{}",
        r.stderr
    );
    // the outputs say the heading is unknown: their radius covers the truth
    let r = run_in(
        d.path(),
        &["evaluate", "--truth", "truth.csv", "o.log", "--json"],
    );
    r.succeeds();
    let v: serde_json::Value = serde_json::from_str(&r.stdout).unwrap();
    let coverage = v["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "coverage {coverage}");
}

#[test]
fn replay_without_a_mapping_warns_that_no_motion_input_arrived() {
    let d = tempfile::tempdir().unwrap();
    // a car's own frames on two buses, none of them the contract's
    let mut log = String::new();
    for i in 0..200 {
        log += &format!("(1700000000.{:06}) can0 024#0102030405060708\n", i * 1000);
        log += &format!(
            "(1700000000.{:06}) can2 0B4#0102030405060708\n",
            i * 1000 + 500
        );
    }
    write(&d.path().join("car.log"), log.as_bytes());
    let r = run_in(d.path(), &["replay", "car.log", "-o", "o.log"]);
    r.succeeds();
    let warning = r
        .stderr
        .lines()
        .find(|l| l.contains("WARN"))
        .unwrap_or_else(|| panic!("a warning: {}", r.stderr));
    for part in [
        "car.log: no motion input arrived",
        "can0 200 frames",
        "can2 200 frames",
        "[vehicle_bus] section in the configuration (--config FILE",
    ] {
        assert!(warning.contains(part), "`{part}` in {warning}");
    }
    // and in --json, for a script
    let r = run_in(d.path(), &["replay", "car.log", "-o", "o.log", "--json"]);
    r.succeeds();
    let v: serde_json::Value = serde_json::from_str(&r.stdout).unwrap();
    let warnings = v["warnings"].as_array().expect("a warnings array");
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().starts_with("no motion input arrived")),
        "{warnings:?}"
    );
    // a mapping on a bus the log does not have: the interface is named
    write(&d.path().join("car.dbc"), car_common::CAR_DBC.as_bytes());
    let toml = car_common::CAR_TOML.replace("interface = \"can0\"", "interface = \"can1\"");
    write(&d.path().join("car.toml"), toml.as_bytes());
    let r = run_in(
        d.path(),
        &["replay", "--config", "car.toml", "car.log", "-o", "o2.log"],
    );
    r.succeeds();
    assert!(
        r.stderr
            .contains("The [vehicle_bus] interface is \"can1\", which the log has no frame on"),
        "{}",
        r.stderr
    );
    // the DBC the configuration reads is one of the inputs: never an output, even forced
    let before = snapshot(d.path());
    run_in(
        d.path(),
        &[
            "replay", "--config", "car.toml", "car.log", "-o", "car.dbc", "--force",
        ],
    )
    .fails_with(&["refusing to write car.dbc: it is the same file as the input"]);
    assert_eq!(snapshot(d.path()), before);
    // a drive with motion input: no such warning
    let d = workdir(&[]);
    let r = run_in(d.path(), &["replay", "input.log", "-o", "o.log"]);
    r.succeeds();
    assert!(!r.stderr.contains("no motion input"), "{}", r.stderr);
}

#[test]
fn demo_says_which_seeds_it_takes_and_why_seed_and_seeds_do_not_mix() {
    let r = run_cmd(bin().args(["demo", "--seeds", "0"]));
    assert_eq!(r.code, Some(2), "{r:#?}");
    assert!(r.stderr.contains("0 is not in 1..=10000"), "{}", r.stderr);
    assert!(!r.stderr.contains("18446744073709551615"), "{}", r.stderr);
    // plan-spacing's Monte Carlo needs two runs for a spread: 0 or 1 is refused, not raised
    let r = run_cmd(bin().args(["plan-spacing", "--monte-carlo", "0"]));
    assert_eq!(r.code, Some(2), "{r:#?}");
    assert!(r.stderr.contains("0 is not in 2..=100000"), "{}", r.stderr);
    for (args, parts) in [
        (
            &["demo", "--seed", "3", "--seeds", "3"][..],
            &["--seed 3 and --seeds 3 do not mix", "give one of the two"][..],
        ),
        (
            &["demo", "--seeds", "2", "--out", "/nonexistent/d"][..],
            &["--out /nonexistent/d and --seeds 2 do not mix"][..],
        ),
    ] {
        // a wrong argument: status 2, as clap gives, with the one line that explains it
        let r = run_cmd(bin().args(args));
        r.fails_with_status(2, parts);
        assert!(!r.stderr.contains("Usage:"), "{}", r.stderr);
    }
}

#[test]
fn an_output_that_is_the_input_is_named_as_the_input_before_two_outputs_on_one_file() {
    let d = workdir(&[]);
    let before = snapshot(d.path());
    let r = run_in(
        d.path(),
        &[
            "replay",
            "input.log",
            "-o",
            "input.log",
            "--nmea",
            "input.log",
        ],
    );
    r.fails_with(&["refusing to write input.log: it is the same file as the input input.log"]);
    assert!(!r.stderr.contains("they are the same file"), "{}", r.stderr);
    write(
        &d.path().join("truth.csv"),
        &fs::read(drive().join("truth.csv")).unwrap(),
    );
    let r = run_in(
        d.path(),
        &[
            "beacons",
            "add",
            "--truth",
            "truth.csv",
            "--every",
            "200",
            "--interface",
            "can1",
            "--sites",
            "input.log",
            "input.log",
            "-o",
            "input.log",
        ],
    );
    r.fails_with(&["refusing to write input.log: it is the same file as the input input.log"]);
    fs::remove_file(d.path().join("truth.csv")).unwrap();
    assert_eq!(snapshot(d.path()), before);
}

#[test]
fn a_message_or_signal_the_dbc_lacks_is_named_where_the_configuration_names_it() {
    // the configuration's file, line and key, then the DBC's own error (file, line, what
    // it has), once, in replay, vehicle check and the same for a signal
    let d = workdir(&[]);
    write(&d.path().join("car.dbc"), CAR_DBC.as_bytes());
    let no_message = CAR_TOML.replace("message = \"SPEED\"", "message = \"SPEEDO\"");
    write(&d.path().join("a.toml"), no_message.as_bytes());
    let no_signal = CAR_TOML.replace("signal = \"YAW_RATE\"", "signal = \"YAWRATE\"");
    write(&d.path().join("b.toml"), no_signal.as_bytes());
    for cmd in [
        &["replay", "--config", "a.toml", "input.log", "-o", "o.log"][..],
        &["vehicle", "check", "--config", "a.toml", "input.log"][..],
    ] {
        run_in(d.path(), cmd).fails_with(&[
            "a.toml:12: [vehicle_bus.distance] message: car.dbc: no message SPEEDO",
            "similar: SPEED",
        ]);
    }
    for cmd in [
        &["replay", "--config", "b.toml", "input.log", "-o", "o.log"][..],
        &["vehicle", "check", "--config", "b.toml", "input.log"][..],
    ] {
        run_in(d.path(), cmd).fails_with(&[
            "b.toml:7: [vehicle_bus.yaw_rate] signal: car.dbc:2: message KINEMATICS has no signal YAWRATE",
        ]);
    }
    // a signal named as its message (SPEED.SPEED, common in real DBCs): the key is
    // `signals`, not the `message` line that quotes the same name
    let same = CAR_TOML.replace("signals = [\"ENCODER\"]", "signals = [\"SPEED\"]");
    write(&d.path().join("c.toml"), same.as_bytes());
    run_in(
        d.path(),
        &["replay", "--config", "c.toml", "input.log", "-o", "o.log"],
    )
    .fails_with(&[
        "c.toml:13: [vehicle_bus.distance] signals: car.dbc:4: message SPEED has no signal SPEED",
    ]);
    assert!(!d.path().join("o.log").exists());
}

#[test]
fn a_device_that_never_ends_a_line_is_refused_not_read_forever() {
    // `/dev/zero` as a configuration, a truth, a log: an error naming it, in bounded memory
    let d = workdir(&[]);
    let out = [
        "replay",
        "input.log",
        "-o",
        "o.log",
        "--config",
        "/dev/zero",
    ];
    run_in(d.path(), &out).fails_with(&["/dev/zero", "not a configuration"]);
    run_in(d.path(), &["replay", "/dev/zero", "-o", "o.log"])
        .fails_with(&["/dev/zero", "no line break in 64 MiB"]);
    run_in(d.path(), &["evaluate", "--truth", "/dev/zero", "input.log"])
        .fails_with(&["/dev/zero", "not a CSV of rows"]);
    write(&d.path().join("car.dbc"), CAR_DBC.as_bytes());
    write(&d.path().join("car.toml"), CAR_TOML.as_bytes());
    run_in(
        d.path(),
        &["vehicle", "check", "--config", "car.toml", "/dev/zero"],
    )
    .fails_with(&["checking /dev/zero", "no line break"]);
    assert!(!d.path().join("o.log").exists());
}

#[test]
fn an_interrupted_command_leaves_neither_its_output_nor_a_temporary_file() {
    // replay reading a log that stalls half-way (a pipe): SIGINT, SIGTERM or SIGHUP while
    // its temporary output exists ends it as the signal does, and removes that file
    use std::io::Write as _;
    use std::os::unix::process::{CommandExt, ExitStatusExt};
    let d = workdir(&[]);
    let log = fs::read(d.path().join("input.log")).unwrap();
    write(&d.path().join("k.out"), b"");
    // a replay fed half the log, once its temporary output exists; `ignore_hup`: started
    // with SIGHUP ignored, as `nohup` starts it
    let stalled = |ignore_hup: bool| {
        let mut cmd = bin();
        cmd.current_dir(d.path())
            .args(["replay", "-", "-o", "k.out", "--force"])
            .stdin(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null());
        if ignore_hup {
            // SAFETY: signal(2) is async-signal-safe, as pre_exec requires.
            unsafe {
                cmd.pre_exec(|| {
                    libc::signal(libc::SIGHUP, libc::SIG_IGN);
                    Ok(())
                });
            }
        }
        let mut child = cmd.spawn().unwrap();
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(&log[..log.len() / 2]).unwrap();
        stdin.flush().unwrap();
        let waited = std::time::Instant::now();
        while !snapshot(d.path()).iter().any(|(n, _)| n.contains(".tmp")) {
            assert!(
                waited.elapsed().as_secs() < 20,
                "no temporary file appeared"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        (child, stdin)
    };
    // SAFETY: kill(2) on our own child's pid.
    let kill = |child: &std::process::Child, sig| unsafe { libc::kill(child.id() as i32, sig) };
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        let (mut child, stdin) = stalled(false);
        assert_eq!(kill(&child, sig), 0);
        let status = child.wait().unwrap();
        drop(stdin);
        assert_eq!(status.signal(), Some(sig), "{status:?}");
        no_temp_files(d.path());
        // the old output is untouched
        assert_eq!(fs::read(d.path().join("k.out")).unwrap(), b"");
    }
    // started with SIGHUP ignored (`nohup`): a hang-up changes nothing, the replay ends
    // with its output
    let (mut child, mut stdin) = stalled(true);
    assert_eq!(kill(&child, libc::SIGHUP), 0);
    std::thread::sleep(std::time::Duration::from_millis(100));
    stdin.write_all(&log[log.len() / 2..]).unwrap();
    drop(stdin);
    assert!(child.wait().unwrap().success());
    assert!(!fs::read(d.path().join("k.out")).unwrap().is_empty());
    no_temp_files(d.path());
}
