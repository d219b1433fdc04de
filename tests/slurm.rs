//! Sharded ablation grids: shards run into a results folder and a merge
//! writes what a single run writes, number for number; and the same through
//! a real single-node Slurm (slurmctld, slurmd, munged from Debian's
//! `slurm-wlm` and `munge`, started here from a temporary configuration)
//! running `scripts/slurm/ablate.sbatch` as a job array and a dependent merge.
//!
//! The Slurm test needs those daemons installed (`scripts/test.sh` does it).
//! Outside CI, `KANODO_SKIP_SLURM=1` skips it with a message; in CI
//! (`CI=true`) it always runs and fails if Slurm cannot start.

mod common;

use common::{arg as s, kanodo, kanodo_ok as ok};
use kanodo::results::ablation::{stored_ablation, Ablation};
use std::fs;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The 4-cell grid of both tests (2 windows x 2 models, one epoch each).
const GRID: [&str; 6] = ["--rates", "50", "--windows", "5,10", "--max-epochs", "1"];

/// V1_01_easy converted into `dir` under its own name (the sequence name in
/// the tables comes from the file).
fn recording_in(dir: &Path) -> PathBuf {
    fs::create_dir_all(dir).unwrap();
    common::converted_fixture(dir, "V1_01_easy")
}

/// The ablation with every cell's measured training time set to zero: the
/// one field that is a stopwatch reading, not a result.
fn without_seconds(mut ablation: Ablation) -> Ablation {
    for cell in &mut ablation.cells {
        cell.seconds = 0.0;
    }
    ablation
}

/// Runs the grid on one machine in `dir`: (its JSON, its table, results folder).
fn local_run(dir: &Path) -> (Ablation, String, PathBuf) {
    let mcap = recording_in(dir);
    let results = dir.join("results");
    let mut args = vec!["ablate", s(&mcap), "--out", s(&results), "--quiet"];
    args.extend(GRID);
    let table = ok(&args);
    let json: Ablation = serde_json::from_slice(&fs::read(results.join("ablation.json")).unwrap()).unwrap();
    assert_eq!(stored_ablation(&mcap).unwrap().as_ref(), Some(&json), "the MCAP holds the result");
    (json, table, results)
}

/// What a single run and a merge both leave: the MCAP's copy, the heat maps
/// byte for byte, and (up to stopwatch readings) the same cells.
fn assert_same_outputs(local: &(Ablation, String, PathBuf), merged_mcap: &Path, merged_dir: &Path) {
    let (local_json, _, local_dir) = local;
    let merged: Ablation =
        serde_json::from_slice(&fs::read(merged_dir.join("ablation.json")).unwrap()).unwrap();
    assert_eq!(stored_ablation(merged_mcap).unwrap().as_ref(), Some(&merged), "the MCAP holds the merge");
    assert_eq!(merged.cells.len(), 4);
    assert_eq!(without_seconds(merged), without_seconds(local_json.clone()));
    for model in ["mlp", "kan"] {
        for metric in ["drmse", "final_chained", "drmse_vs_zero"] {
            let name = format!("ablation_{model}_{metric}.svg");
            assert!(
                fs::read(local_dir.join(&name)).unwrap() == fs::read(merged_dir.join(&name)).unwrap(),
                "{name} differs"
            );
        }
    }
}

#[test]
fn three_shards_and_a_merge_equal_one_local_run_number_for_number() {
    let dir = tempfile::tempdir().unwrap();
    let local = local_run(&dir.path().join("local"));
    let mcap = recording_in(&dir.path().join("sharded"));
    let results = dir.path().join("sharded").join("results");
    let shard = |k: &str| {
        let mut args = vec!["ablate", s(&mcap), "--shard", k, "--out", s(&results), "--quiet", "--json"];
        args.extend(GRID);
        serde_json::from_str::<Ablation>(&ok(&args)).unwrap()
    };
    // 4 cells over 3 shards: 1, 1 and 2 cells, in grid order.
    let first = shard("1/3");
    assert_eq!(first.cells.len(), 1);
    assert_eq!(stored_ablation(&mcap).unwrap(), None, "a shard leaves the MCAP alone");
    let merge_args = ["ablate", s(&mcap), "--merge", s(&results), "--quiet"];
    let early = kanodo(&merge_args);
    let message = String::from_utf8_lossy(&early.stderr);
    assert!(!early.status.success() && message.contains("lacks 3 of 4 cells"), "{message}");
    assert_eq!(shard("2/3").cells.len(), 1);
    let third = shard("3/3");
    assert_eq!(third.cells.len(), 2);
    // A cell with a stored result is not trained again: same stopwatch reading.
    assert_eq!(shard("3/3"), third);
    let table = ok(&merge_args);
    assert_eq!(table, local.1, "merged table");
    assert_same_outputs(&local, &mcap, &results);
    // A shard of another grid refuses the folder rather than mixing grids.
    let other = kanodo(&["ablate", s(&mcap), "--shard", "1/2", "--out", s(&results), "--rates", "25"]);
    let message = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success() && message.contains("another grid"), "{message}");
}

/// Daemons started by this test, and the configuration they run under;
/// dropping it cancels any job still running and kills them, also on failure.
struct Daemons(Vec<(&'static str, Child)>, PathBuf);

impl Drop for Daemons {
    fn drop(&mut self) {
        // Jobs first, so no slurmstepd or kanodo outlives its slurmd.
        for state in ["--state=PENDING", "--state=RUNNING"] {
            let _ = Command::new("scancel")
                .env("SLURM_CONF", &self.1)
                .args(["--full", state])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
        }
        for (_, child) in self.0.iter_mut().rev() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Daemons {
    /// Fails naming the daemon (and its log) if one has exited already.
    fn check_running(&mut self, logs: &Path) {
        for (name, child) in &mut self.0 {
            if let Ok(Some(status)) = child.try_wait() {
                let log = fs::read_to_string(logs.join(format!("{name}.log"))).unwrap_or_default();
                panic!("{name} exited ({status}); its log ends:\n{}", tail(&log));
            }
        }
    }
}

fn tail(text: &str) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn spawn(name: &'static str, program: &str, args: &[String], logs: &Path) -> (&'static str, Child) {
    let out = fs::File::create(logs.join(format!("{name}.out"))).unwrap();
    let child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .unwrap_or_else(|e| panic!("starting {program}: {e} (scripts/test.sh installs slurm-wlm and munge)"));
    (name, child)
}

/// munged, slurmctld and slurmd for one node named localhost with 2 CPUs,
/// everything (key, socket, state, spool, logs) under `root`.
fn start_slurm(root: &Path) -> (Daemons, PathBuf) {
    // munged insists that every directory up to its socket is world-executable.
    use std::os::unix::fs::PermissionsExt;
    fs::set_permissions(root, fs::Permissions::from_mode(0o755)).unwrap();
    for sub in ["state", "spool"] {
        fs::create_dir_all(root.join(sub)).unwrap();
    }
    let key: Vec<u8> = (0..1024).map(|_| rand::random::<u8>()).collect();
    let key_file = root.join("munge.key");
    fs::write(&key_file, key).unwrap();
    fs::set_permissions(&key_file, fs::Permissions::from_mode(0o600)).unwrap();
    let socket = root.join("munge.sock");
    let p = |name: &str| root.join(name).to_string_lossy().into_owned();
    let user = String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout).unwrap();
    let conf = root.join("slurm.conf");
    fs::write(
        &conf,
        format!(
            "ClusterName=kanodotest\n\
             SlurmctldHost=localhost\n\
             SlurmUser={user}\n\
             SlurmctldPort={ctld}\n\
             SlurmdPort={slurmd}\n\
             AuthType=auth/munge\n\
             CredType=cred/munge\n\
             AuthInfo=socket={socket}\n\
             StateSaveLocation={state}\n\
             SlurmdSpoolDir={spool}\n\
             SlurmctldPidFile={ctld_pid}\n\
             SlurmdPidFile={slurmd_pid}\n\
             SlurmctldLogFile={ctld_log}\n\
             SlurmdLogFile={slurmd_log}\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             JobAcctGatherType=jobacct_gather/none\n\
             AccountingStorageType=accounting_storage/none\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_Core\n\
             SlurmdParameters=config_overrides\n\
             ReturnToService=2\n\
             MpiDefault=none\n\
             MailProg=/bin/true\n\
             NodeName=localhost CPUs=2 State=UNKNOWN\n\
             PartitionName=test Nodes=localhost Default=YES MaxTime=INFINITE State=UP\n",
            user = user.trim(),
            ctld = free_port(),
            slurmd = free_port(),
            socket = socket.display(),
            state = p("state"),
            spool = p("spool"),
            ctld_pid = p("slurmctld.pid"),
            slurmd_pid = p("slurmd.pid"),
            ctld_log = p("slurmctld.log"),
            slurmd_log = p("slurmd.log"),
        ),
    )
    .unwrap();
    let mut daemons = Daemons(Vec::new(), conf.clone());
    let munged_args: Vec<String> = vec![
        "--foreground".into(),
        format!("--socket={}", socket.display()),
        format!("--key-file={}", key_file.display()),
        format!("--pid-file={}", p("munged.pid")),
        format!("--log-file={}", p("munged.log")),
        format!("--seed-file={}", p("munged.seed")),
    ];
    daemons.0.push(spawn("munged", "munged", &munged_args, root));
    wait_for(Duration::from_secs(20), "the munge socket", || socket.exists(), &mut daemons, root);
    let conf_arg = conf.to_string_lossy().into_owned();
    daemons.0.push(spawn("slurmctld", "slurmctld", &["-D".into(), "-f".into(), conf_arg.clone()], root));
    let node = ["-D", "-N", "localhost", "-f", &conf_arg].map(String::from);
    daemons.0.push(spawn("slurmd", "slurmd", &node, root));
    let idle = || {
        Command::new("sinfo")
            .env("SLURM_CONF", &conf)
            .args(["--noheader", "--format=%t"])
            .output()
            .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "idle")
    };
    wait_for(Duration::from_secs(60), "the node to be idle", idle, &mut daemons, root);
    (daemons, conf)
}

fn wait_for(limit: Duration, what: &str, mut done: impl FnMut() -> bool, daemons: &mut Daemons, logs: &Path) {
    let started = Instant::now();
    while !done() {
        daemons.check_running(logs);
        assert!(started.elapsed() < limit, "waited {limit:?} for {what}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// JobState of a job as `scontrol show job` reports it (finished jobs stay
/// listed for MinJobAge, 300 s by default).
fn job_state(conf: &Path, job: &str) -> String {
    let out = Command::new("scontrol").env("SLURM_CONF", conf).args(["show", "job", job]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let states: Vec<&str> = text.split_whitespace().filter_map(|w| w.strip_prefix("JobState=")).collect();
    // An array lists one record per task: report the first that is not done.
    states.iter().find(|s| **s != "COMPLETED").or(states.first()).unwrap_or(&"UNKNOWN").to_string()
}

#[test]
fn slurm_job_array_shards_the_grid_and_the_dependent_merge_equals_a_local_run() {
    if std::env::var("CI").as_deref() != Ok("true") && std::env::var_os("KANODO_SKIP_SLURM").is_some() {
        eprintln!("skipped: KANODO_SKIP_SLURM is set (CI never skips this test)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let slurm_root = dir.path().join("slurm");
    fs::create_dir_all(&slurm_root).unwrap();
    let (mut daemons, conf) = start_slurm(&slurm_root);

    let mcap = recording_in(&dir.path().join("cluster"));
    let results = dir.path().join("cluster").join("results");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm/ablate.sbatch");
    let submitted = Command::new("bash")
        .arg(&script)
        .args(["2", s(&mcap), s(&results)])
        .args(GRID)
        .env("SLURM_CONF", &conf)
        .env("KANODO", env!("CARGO_BIN_EXE_kanodo"))
        .env("KANODO_SHARD_CPUS", "1")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&submitted.stdout).into_owned();
    assert!(submitted.status.success(), "submitting failed: {}", String::from_utf8_lossy(&submitted.stderr));
    let job = |kind: &str| {
        stdout
            .lines()
            .find_map(|l| l.strip_prefix(kind)?.strip_prefix(' '))
            .unwrap_or_else(|| panic!("no {kind} job id in {stdout:?}"))
            .to_string()
    };
    let (array, merge) = (job("array"), job("merge"));

    // Meanwhile, the same grid on this machine.
    let local = local_run(&dir.path().join("local"));

    let logs = |results: &Path| {
        let mut text = String::new();
        for entry in fs::read_dir(results.join("logs")).into_iter().flatten().flatten() {
            let body = fs::read_to_string(entry.path()).unwrap_or_default();
            text += &format!("--- {}\n{}\n", entry.path().display(), tail(&body));
        }
        text
    };
    let started = Instant::now();
    loop {
        daemons.check_running(&slurm_root);
        let (array_state, merge_state) = (job_state(&conf, &array), job_state(&conf, &merge));
        if merge_state == "COMPLETED" {
            break;
        }
        let failed = |s: &str| ["FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY"].contains(&s);
        assert!(
            !failed(&array_state) && !failed(&merge_state),
            "array {array_state}, merge {merge_state}\n{}",
            logs(&results)
        );
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "jobs still {array_state}/{merge_state} after 15 min\n{}",
            logs(&results)
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let table = fs::read_to_string(results.join("table.txt")).unwrap();
    assert_eq!(table, local.1, "the merged table differs from the local run's\n{}", logs(&results));
    assert!(results.join("logs/shard-1.out").exists() && results.join("logs/shard-2.out").exists());
    assert_same_outputs(&local, &mcap, &results);
    drop(daemons);
}
