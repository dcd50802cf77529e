//! A real single-node Slurm cluster for the tests and the benchmark: Debian's slurm-wlm and
//! munge (tests/run-all.sh installs them), started here in the foreground (there is no systemd)
//! with every file in a temporary directory: the munge key and socket, slurm.conf with this
//! machine's host name and 2 CPUs, the state and spool directories, the logs. The daemons listen
//! on 127.0.0.1 only, on ports picked free at start; dropping the cluster cancels its jobs and
//! stops the daemons.
#![allow(dead_code)] // the test and the benchmark use different subsets

use std::io::Read;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// CPUs the node offers (this machine has 2).
pub const NODE_CPUS: usize = 2;

pub struct SlurmCluster {
    pub dir: tempfile::TempDir,
    conf: PathBuf,
    daemons: Vec<(&'static str, Child)>,
}

const TOOLS: [&str; 8] = [
    "munged",
    "slurmctld",
    "slurmd",
    "sbatch",
    "squeue",
    "scontrol",
    "scancel",
    "sinfo",
];

fn find_tool(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/usr/bin", "/sbin"].map(PathBuf::from))
        .map(|dir| dir.join(name))
        .find(|candidate| candidate.is_file())
}

fn tool(name: &str) -> PathBuf {
    find_tool(name).unwrap_or_else(|| {
        panic!(
            "{name} not found: this test needs a real Slurm (Debian packages slurm-wlm and munge; \
             tests/run-all.sh installs them with apt-get install -y slurm-wlm munge)"
        )
    })
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|listener| listener.local_addr())
        .map(|address| address.port())
        .expect("a free port on 127.0.0.1")
}

fn short_hostname() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").expect("the host name");
    name.trim()
        .split('.')
        .next()
        .unwrap_or_default()
        .to_string()
}

fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
    let started = Instant::now();
    while started.elapsed() < timeout {
        if done() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    eprintln!("timed out after {timeout:?} waiting for {what}");
    false
}

/// One line of `scontrol show job -o`: the fields as `KEY=VALUE`.
#[derive(Debug, Clone)]
pub struct JobRecord {
    fields: Vec<(String, String)>,
}

impl JobRecord {
    pub fn get(&self, key: &str) -> &str {
        self.fields
            .iter()
            .find(|(k, _)| k == key)
            .map_or("", |(_, v)| v.as_str())
    }
    pub fn state(&self) -> &str {
        self.get("JobState")
    }
    /// `12_3` for an array task, `12` otherwise.
    pub fn name(&self) -> String {
        match self.get("ArrayTaskId") {
            "" => self.get("JobId").to_string(),
            task => format!("{}_{task}", self.get("ArrayJobId")),
        }
    }
}

impl SlurmCluster {
    pub fn start() -> Self {
        let paths: Vec<PathBuf> = TOOLS.iter().map(|name| tool(name)).collect();
        let dir = tempfile::tempdir().expect("tempdir");
        let root = dir.path().to_path_buf();
        for sub in ["munge", "state", "spool", "log"] {
            std::fs::create_dir_all(root.join(sub)).expect("cluster directories");
        }
        // munged wants the key private to its user and the socket's directory reachable.
        std::fs::set_permissions(root.join("munge"), std::fs::Permissions::from_mode(0o755))
            .expect("chmod munge dir");
        let key = root.join("munge/munge.key");
        let mut bytes = vec![0u8; 1024];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut random| random.read_exact(&mut bytes))
            .expect("random bytes for the munge key");
        std::fs::write(&key, &bytes).expect("write the munge key");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600))
            .expect("chmod the munge key");
        let socket = root.join("munge/munge.socket");
        let host = short_hostname();
        let conf = root.join("slurm.conf");
        std::fs::write(&conf, slurm_conf(&root, &host, &socket)).expect("write slurm.conf");

        let mut cluster = SlurmCluster {
            dir,
            conf,
            daemons: Vec::new(),
        };
        let root = cluster.dir.path().to_path_buf();
        let log = |name: &str| {
            let file = std::fs::File::create(root.join("log").join(name)).expect("a log file");
            Stdio::from(file)
        };
        let munged = Command::new(&paths[0])
            .args(["--foreground", "--force"])
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--key-file={}", key.display()))
            .arg(format!(
                "--pid-file={}",
                root.join("munge/munged.pid").display()
            ))
            .arg(format!(
                "--log-file={}",
                root.join("log/munged.log").display()
            ))
            .arg(format!(
                "--seed-file={}",
                root.join("munge/munged.seed").display()
            ))
            .stdout(log("munged.out"))
            .stderr(log("munged.err"))
            .spawn()
            .expect("start munged");
        cluster.daemons.push(("munged", munged));
        if !wait_until("the munge socket", Duration::from_secs(10), || {
            socket.exists()
        }) {
            cluster.fail_start("munged did not create its socket");
        }
        for (name, path, args) in [
            ("slurmctld", &paths[1], vec!["-D".to_string()]),
            (
                "slurmd",
                &paths[2],
                vec!["-D".to_string(), "-N".to_string(), host],
            ),
        ] {
            let child = cluster
                .command(path.to_str().expect("UTF-8 tool path"))
                .args(&args)
                .stdout(log(&format!("{name}.out")))
                .stderr(log(&format!("{name}.err")))
                .spawn()
                .unwrap_or_else(|error| panic!("start {name}: {error}"));
            cluster.daemons.push((name, child));
        }
        let idle = wait_until("the node to be idle", Duration::from_secs(60), || {
            cluster
                .command("sinfo")
                .args(["-h", "-o", "%T"])
                .output()
                .is_ok_and(|out| String::from_utf8_lossy(&out.stdout).trim() == "idle")
        });
        if !idle {
            cluster.fail_start("the Slurm node never became idle");
        }
        cluster
    }

    fn fail_start(&self, why: &str) -> ! {
        panic!("Slurm could not be started: {why}\n{}", self.logs());
    }

    /// The daemons' logs, for a failure message.
    pub fn logs(&self) -> String {
        let mut text = String::new();
        if let Ok(entries) = std::fs::read_dir(self.dir.path().join("log")) {
            for entry in entries.flatten() {
                let body = std::fs::read_to_string(entry.path()).unwrap_or_default();
                let tail: Vec<&str> = body.lines().rev().take(30).collect();
                text.push_str(&format!("--- {}\n", entry.path().display()));
                for line in tail.into_iter().rev() {
                    text.push_str(line);
                    text.push('\n');
                }
            }
        }
        text
    }

    /// A Slurm command (or any program) talking to this cluster.
    pub fn command(&self, program: &str) -> Command {
        let mut command = Command::new(program);
        command.env("SLURM_CONF", &self.conf);
        command
    }

    /// Runs a command to success and returns its standard output.
    pub fn run(&self, command: &mut Command) -> String {
        let output = command.output().expect("run a command");
        assert!(
            output.status.success(),
            "{command:?}: {}\nstdout:\n{}\nstderr:\n{}\n{}",
            output.status,
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr),
            self.logs()
        );
        String::from_utf8_lossy(&output.stdout).into_owned()
    }

    /// Every record of a job (one per array task).
    pub fn jobs(&self, job: &str) -> Vec<JobRecord> {
        let output = self
            .command("scontrol")
            .args(["show", "job", "-o", job])
            .output()
            .expect("scontrol");
        String::from_utf8_lossy(&output.stdout)
            .lines()
            .filter(|line| line.starts_with("JobId="))
            .map(|line| JobRecord {
                fields: line
                    .split_whitespace()
                    .filter_map(|field| field.split_once('='))
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect(),
            })
            .collect()
    }

    /// Waits until none of `jobs` is pending or running; panics after `timeout`.
    pub fn wait_finished(&self, jobs: &[&str], timeout: Duration) {
        let list = jobs.join(",");
        let finished = wait_until(&format!("jobs {list}"), timeout, || {
            self.command("squeue")
                .args(["-h", "-o", "%i", "-j", &list])
                .output()
                .is_ok_and(|out| out.status.success() && out.stdout.trim_ascii().is_empty())
        });
        if !finished {
            let queue = self
                .command("squeue")
                .output()
                .map(|out| String::from_utf8_lossy(&out.stdout).into_owned())
                .unwrap_or_default();
            panic!(
                "jobs {list} did not finish in {timeout:?}\n{queue}\n{}",
                self.logs()
            );
        }
    }

    /// Waits until `test` holds; panics after `timeout`.
    pub fn wait_for(&self, what: &str, timeout: Duration, test: impl FnMut() -> bool) {
        if !wait_until(what, timeout, test) {
            panic!("timed out waiting for {what}\n{}", self.logs());
        }
    }
}

impl Drop for SlurmCluster {
    fn drop(&mut self) {
        // Jobs first (their steps are children of slurmd), then the daemons, newest first.
        let user = std::env::var("USER").unwrap_or_else(|_| "root".to_string());
        let _ = self
            .command("scancel")
            .args(["--full", "--user", &user])
            .status();
        for (name, child) in self.daemons.iter_mut().rev() {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let stopped = wait_until(name, Duration::from_secs(10), || {
                child.try_wait().is_ok_and(|status| status.is_some())
            });
            if !stopped {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}

fn slurm_conf(root: &Path, host: &str, socket: &Path) -> String {
    let path = |sub: &str| root.join(sub).display().to_string();
    let mut ports = (free_port(), free_port());
    while ports.0 == ports.1 {
        ports.1 = free_port();
    }
    format!(
        "# A one-node test cluster: every path under {root}, daemons as root on 127.0.0.1.
ClusterName=auvpilot-test
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
CommunicationParameters=NoInAddrAny,NoCtldInAddrAny
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={socket}
CredType=cred/munge
StateSaveLocation={state}
SlurmdSpoolDir={spool}
SlurmctldPidFile={ctld_pid}
SlurmdPidFile={d_pid}
SlurmctldLogFile={ctld_log}
SlurmdLogFile={d_log}
# No cgroups: process tracking by /proc, no task binding, no accounting database.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
# Schedule often: a test waits for the tasks and the dependent merge job.
SchedulerType=sched/backfill
SchedulerParameters=bf_interval=1,sched_min_interval=100000
ReturnToService=2
NodeName={host} NodeAddr=127.0.0.1 CPUs={NODE_CPUS} State=UNKNOWN
PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP
",
        root = root.display(),
        ctld_port = ports.0,
        d_port = ports.1,
        socket = socket.display(),
        state = path("state"),
        spool = path("spool"),
        ctld_pid = path("slurmctld.pid"),
        d_pid = path("slurmd.pid"),
        ctld_log = path("log/slurmctld.log"),
        d_log = path("log/slurmd.log"),
    )
}
