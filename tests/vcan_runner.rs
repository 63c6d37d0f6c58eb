//! The CAN test runner itself (`vcan-scripts/run-in-vm.sh`), proven with can-utils only:
//! a real SocketCAN bus carries frames (`vcan-scripts/selftest.sh`), the command's stdout,
//! stderr and exit status come back, and a command that hangs is killed at the timeout.
//!
//! In the VM when this host's kernel has no CAN support (about 15 s), natively otherwise.
//! Missing VM prerequisites fail the test: run `tools/install-test-deps.sh`.
use std::path::PathBuf;
use std::process::{Command, Output};

fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("vcan-scripts")
        .join(name)
}

fn run_in_vm(args: &[&str]) -> Output {
    Command::new("bash")
        .arg(script("run-in-vm.sh"))
        .args(args)
        .output()
        .expect("run vcan-scripts/run-in-vm.sh")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

// One test, so that two VMs never compete for the CPUs (selftest measures a full-load second).
#[test]
fn a_real_can_bus_runs_commands_and_carries_back_output_status_and_timeouts() {
    let check = run_in_vm(&["--check"]);
    assert!(
        check.status.success(),
        "no CAN bus to test on; run tools/install-test-deps.sh (as root).\n{}",
        text(&check.stderr)
    );

    // can-utils on vcan0: cansend -> candump, cangen -g 0 seen by canbusload.
    let selftest = script("selftest.sh");
    let out = run_in_vm(&[
        "--copy",
        selftest.to_str().unwrap(),
        "--",
        "bash",
        "-c",
        "bash selftest.sh && echo 'to stderr' >&2 && exit 42",
    ]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    println!("{stdout}\n{stderr}");
    for check in [
        "PASS: vcan0 is up, txqueuelen 1000",
        "PASS: cansend -> candump",
        "PASS: cangen -g 0 for 1 s",
        "PASS: canbusload saw the load",
    ] {
        assert!(
            stdout.contains(check),
            "selftest: no `{check}` in:\n{stdout}\n{stderr}"
        );
    }
    assert!(!stdout.contains("FAIL"), "selftest failed:\n{stdout}");
    assert!(
        stderr.contains("to stderr"),
        "the command's stderr did not come back:\n{stderr}"
    );
    assert_eq!(
        out.status.code(),
        Some(42),
        "the command's exit status did not come back"
    );

    // A command that never ends: killed at the timeout, loudly, status 124.
    let out = run_in_vm(&["--timeout", "3", "--", "sleep", "600"]);
    let stderr = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(124),
        "timeout status; stderr:\n{stderr}"
    );
    assert!(
        stderr.contains("TIMEOUT"),
        "the timeout was not reported:\n{stderr}"
    );
}
