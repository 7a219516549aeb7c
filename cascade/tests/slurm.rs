//! The campaign's Slurm array job (`deploy/campaign/campaign.sbatch`) run for real: a one-node
//! Slurm cluster the test starts itself (munged, slurmctld and slurmd on ports it picks, in a
//! folder of its own), the job submitted as docs/campaign.md says, its shards merged into the
//! campaign.json one run gives, byte for byte. It runs where Slurm is installed and the test is
//! root (slurmd launches the jobs), and says SKIPPED with the reason where not.

use cascade::campaign::CampaignFile;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Shards, as array tasks.
const SHARDS: usize = 3;
/// How long the cluster may take to come up.
const UP_WITHIN: Duration = Duration::from_secs(60);

fn root() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).to_path_buf()
}

fn on_path(bin: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|p| std::env::split_paths(&p).any(|d| d.join(bin).is_file()))
        || ["/usr/sbin", "/sbin"]
            .iter()
            .any(|d| Path::new(d).join(bin).is_file())
}

/// The daemons, stopped when the test ends however it ends.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    daemons: Vec<Child>,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for d in self.daemons.iter_mut().rev() {
            let _ = d.kill();
            let _ = d.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

impl Cluster {
    fn start() -> Cluster {
        let dir = std::env::temp_dir().join(format!("cascade-slurm-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for sub in ["state", "spool", "results"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        let mut c = Cluster {
            conf: dir.join("slurm.conf"),
            dir,
            daemons: Vec::new(),
        };
        let d = c.dir.clone();
        // a munge key of its own, and munged on its own socket
        let mut key = [0u8; 128];
        {
            use std::io::Read;
            std::fs::File::open("/dev/urandom")
                .unwrap()
                .read_exact(&mut key)
                .unwrap();
        }
        std::fs::write(d.join("munge.key"), key).unwrap();
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(d.join("munge.key"), std::fs::Permissions::from_mode(0o600))
                .unwrap();
        }
        let socket = d.join("munge.sock");
        c.daemons.push(
            Command::new("munged")
                .arg("--foreground")
                .arg("--force")
                .arg(format!("--socket={}", socket.display()))
                .arg(format!("--key-file={}", d.join("munge.key").display()))
                .arg(format!("--pid-file={}", d.join("munged.pid").display()))
                .arg(format!("--log-file={}", d.join("munged.log").display()))
                .arg(format!("--seed-file={}", d.join("munged.seed").display()))
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("munged starts"),
        );
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .unwrap()
            .trim()
            .to_string();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let conf = format!(
            "ClusterName=cascade-test
SlurmctldHost={host}(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={socket}
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
StateSaveLocation={d}/state
SlurmdSpoolDir={d}/spool
SlurmctldPidFile={d}/slurmctld.pid
SlurmdPidFile={d}/slurmd.pid
SlurmctldLogFile={d}/slurmctld.log
SlurmdLogFile={d}/slurmd.log
SlurmctldPort={ctld}
SlurmdPort={slurmd}
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN
PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP
",
            socket = socket.display(),
            d = d.display(),
            ctld = free_port(),
            slurmd = free_port(),
        );
        std::fs::write(&c.conf, conf).unwrap();
        // munged first: the Slurm daemons authenticate through it from their first message
        let t0 = Instant::now();
        while !socket.exists() {
            assert!(t0.elapsed() < UP_WITHIN, "munged did not create its socket");
            std::thread::sleep(Duration::from_millis(50));
        }
        for daemon in ["slurmctld", "slurmd"] {
            c.daemons.push(
                Command::new(daemon)
                    .arg("-D")
                    .arg("-f")
                    .arg(&c.conf)
                    .env("SLURM_CONF", &c.conf)
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .spawn()
                    .unwrap_or_else(|e| panic!("{daemon} starts: {e}")),
            );
        }
        let t0 = Instant::now();
        loop {
            let out = c.slurm("sinfo").args(["-h", "-o", "%T"]).output().unwrap();
            let state = String::from_utf8_lossy(&out.stdout).trim().to_string();
            if state == "idle" {
                break;
            }
            assert!(
                t0.elapsed() < UP_WITHIN,
                "the node is {state:?}, not idle, after {UP_WITHIN:?}: see {}",
                c.dir.display()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        c
    }

    fn slurm(&self, cmd: &str) -> Command {
        let mut c = Command::new(cmd);
        c.env("SLURM_CONF", &self.conf);
        c
    }
}

#[test]
fn the_slurm_array_job_flies_the_shards_that_merge_into_the_campaign_one_run_gives() {
    let missing: Vec<&str> = ["munged", "slurmctld", "slurmd", "sbatch", "sinfo"]
        .into_iter()
        .filter(|b| !on_path(b))
        .collect();
    if !missing.is_empty() {
        println!(
            "SKIPPED: no Slurm here ({} not installed; Debian: apt install slurmctld slurmd slurm-client munge)",
            missing.join(", ")
        );
        return;
    }
    // SAFETY: geteuid has no preconditions and cannot fail
    if unsafe { libc::geteuid() } != 0 {
        println!(
            "SKIPPED: slurmd must run as root to launch the array's tasks; this test is not root"
        );
        return;
    }
    let cluster = Cluster::start();
    let d = &cluster.dir;
    // the shipped campaign, cut to a few short runs of two controllers
    let (mut c, _) = CampaignFile::load(&root().join("configs/campaign.toml")).unwrap();
    c.campaign.flight = root().join("configs/default.toml");
    c.campaign.runs = 5;
    c.campaign.duration_s = 3.0;
    c.campaign.window_s = [1.0, 3.0];
    c.campaign.controllers = vec![
        "quad_1level+motor+observer".into(),
        "quad_1level+indi+observer+guard".into(),
    ];
    c.uncertainty.rotor_loss_at_s = [1.0, 2.0];
    let campaign = d.join("campaign.toml");
    std::fs::write(&campaign, toml::to_string(&c).unwrap()).unwrap();
    let cascade = env!("CARGO_BIN_EXE_cascade");
    let results = d.join("results");
    let status = cluster
        .slurm("sbatch")
        .arg("--wait")
        .arg(format!("--array=0-{}", SHARDS - 1))
        .arg(format!("--output={}/task-%a.log", d.display()))
        .arg(format!(
            "--export=ALL,CASCADE={cascade},CAMPAIGN={},RESULTS={}",
            campaign.display(),
            results.display()
        ))
        .arg(root().join("deploy/campaign/campaign.sbatch"))
        .current_dir(root())
        .status()
        .unwrap();
    let logs: String = (0..SHARDS)
        .map(|k| std::fs::read_to_string(d.join(format!("task-{k}.log"))).unwrap_or_default())
        .collect();
    assert!(status.success(), "the array job failed: {logs}");
    // each task flew its own shard, under Slurm
    for k in 0..SHARDS {
        let shard = results
            .join(k.to_string())
            .join(format!("shard-{k}-of-{SHARDS}.json"));
        assert!(
            shard.is_file(),
            "task {k} wrote no {}: {logs}",
            shard.display()
        );
    }
    // `cascade` with `args`, which must succeed
    let run = |args: &mut Command| {
        let out = args.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let merged = d.join("merged");
    run(Command::new(cascade)
        .args(["campaign", "merge"])
        .args((0..SHARDS).map(|k| results.join(k.to_string())))
        .arg("--out")
        .arg(&merged)
        .arg("--no-plots"));
    let single = d.join("single");
    run(Command::new(cascade)
        .args(["campaign", "--no-plots", "--config"])
        .arg(&campaign)
        .arg("--out")
        .arg(&single));
    let read = |p: &Path| std::fs::read(p.join("campaign.json")).unwrap();
    assert!(
        read(&merged) == read(&single),
        "the merged shards differ from one run of the campaign"
    );
}
