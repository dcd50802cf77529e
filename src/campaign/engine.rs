//! What a batch engine tells a campaign through its environment: which shard this task runs
//! (a Slurm job array's task, a Kubernetes Indexed Job's completion index) and how many CPUs it
//! was granted (`SLURM_CPUS_PER_TASK`, the cgroup CPU quota, the CPU affinity mask).
//!
//! Everything here is a pure function of the variables and file contents handed in
//! ([`EngineEnv`], [`CpuFacts`]); [`EngineEnv::from_process`] and [`CpuFacts::read`] are the
//! only parts that look at the process, so the rules are tested on any values.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::{CampaignError, Shard};

/// The variables this module reads.
pub const SLURM_TASK_ID: &str = "SLURM_ARRAY_TASK_ID";
pub const SLURM_TASK_COUNT: &str = "SLURM_ARRAY_TASK_COUNT";
pub const SLURM_TASK_MIN: &str = "SLURM_ARRAY_TASK_MIN";
pub const SLURM_TASK_MAX: &str = "SLURM_ARRAY_TASK_MAX";
pub const SLURM_TASK_STEP: &str = "SLURM_ARRAY_TASK_STEP";
pub const SLURM_CPUS_PER_TASK: &str = "SLURM_CPUS_PER_TASK";
pub const K8S_COMPLETION_INDEX: &str = "JOB_COMPLETION_INDEX";
pub const SHARD_COUNT: &str = "AUVPILOT_SHARD_COUNT";

const ALL_VARIABLES: [&str; 8] = [
    SLURM_TASK_ID,
    SLURM_TASK_COUNT,
    SLURM_TASK_MIN,
    SLURM_TASK_MAX,
    SLURM_TASK_STEP,
    SLURM_CPUS_PER_TASK,
    K8S_COMPLETION_INDEX,
    SHARD_COUNT,
];

/// The engine's variables, as found (unparsed, so that an error can quote the value).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EngineEnv {
    values: BTreeMap<&'static str, String>,
}

impl EngineEnv {
    pub fn from_process() -> Self {
        Self::from_lookup(|name| std::env::var(name).ok())
    }

    /// From any lookup (a test's table); empty values count as unset.
    pub fn from_lookup(lookup: impl Fn(&str) -> Option<String>) -> Self {
        let values = ALL_VARIABLES
            .iter()
            .filter_map(|name| {
                let value = lookup(name)?;
                (!value.trim().is_empty()).then(|| (*name, value.trim().to_string()))
            })
            .collect();
        EngineEnv { values }
    }

    fn get(&self, name: &str) -> Option<&str> {
        self.values.get(name).map(String::as_str)
    }

    /// A variable as a whole number, `None` when unset.
    fn number(&self, name: &str) -> Result<Option<usize>, CampaignError> {
        self.get(name)
            .map(|value| {
                value
                    .parse::<usize>()
                    .map_err(|_| engine(format!("{name}={value}: not a whole number")))
            })
            .transpose()
    }

    fn required(&self, name: &str, why: &str) -> Result<usize, CampaignError> {
        self.number(name)?
            .ok_or_else(|| engine(format!("{name} is not set ({why})")))
    }
}

fn engine(message: String) -> CampaignError {
    CampaignError::Engine(message)
}

/// The shard a task runs and where it came from (for the start-up line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShardChoice {
    pub shard: Shard,
    /// E.g. `--shard 2/4`, `SLURM_ARRAY_TASK_ID=2 of 1-4`; empty for the whole campaign.
    pub origin: String,
}

/// The shard count given with `--shard-count` or, failing that, `AUVPILOT_SHARD_COUNT`, and how
/// to name it in a message.
fn explicit_count(
    env: &EngineEnv,
    flag: Option<usize>,
) -> Result<Option<(usize, String)>, CampaignError> {
    let (count, named) = match (flag, env.number(SHARD_COUNT)?) {
        (Some(count), _) => (count, format!("--shard-count {count}")),
        (None, Some(count)) => (count, format!("{SHARD_COUNT}={count}")),
        (None, None) => return Ok(None),
    };
    if count == 0 {
        return Err(engine(format!(
            "{named}: a campaign needs at least 1 shard"
        )));
    }
    Ok(Some((count, named)))
}

/// The shard to run: `--shard I/N` when given; else a Slurm array task's or a Kubernetes
/// Indexed Job's; else the whole campaign.
///
/// Slurm: shard = `SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN + 1` of `SLURM_ARRAY_TASK_COUNT`,
/// for a consecutive array only (a stepped or sparse one would leave shards nobody runs). With a
/// shard count given (`--shard-count N` or `AUVPILOT_SHARD_COUNT`), the task id itself is the
/// shard number in 1..=N: that is how single missing shards are resubmitted
/// (`sbatch --array=3`, whose task count is 1).
///
/// Kubernetes: shard = `JOB_COMPLETION_INDEX + 1` (the index is 0-based) of the shard count,
/// which must be given (the Job's `completions`; the pod is not told it).
pub fn choose_shard(
    cli_shard: Option<&str>,
    cli_count: Option<usize>,
    env: &EngineEnv,
) -> Result<ShardChoice, CampaignError> {
    if let Some(text) = cli_shard {
        if let Some(count) = cli_count {
            return Err(engine(format!(
                "--shard-count {count} goes with an engine's task index; --shard {text} already names the count"
            )));
        }
        let shard: Shard = text.parse()?;
        return Ok(ShardChoice {
            shard,
            origin: format!("--shard {shard}"),
        });
    }
    let count = explicit_count(env, cli_count)?;
    match (env.get(SLURM_TASK_ID), env.get(K8S_COMPLETION_INDEX)) {
        (Some(slurm), Some(k8s)) => Err(engine(format!(
            "both {SLURM_TASK_ID}={slurm} and {K8S_COMPLETION_INDEX}={k8s} are set: cannot tell which engine's index to use; pass --shard I/N"
        ))),
        (Some(_), None) => slurm_shard(env, count),
        (None, Some(_)) => kubernetes_shard(env, count),
        (None, None) => match (cli_count, count) {
            (Some(_), Some((_, named))) => Err(engine(format!(
                "{named} without {SLURM_TASK_ID} or {K8S_COMPLETION_INDEX}: outside an engine, give --shard I/N"
            ))),
            // AUVPILOT_SHARD_COUNT left in a shell's environment does not shard a local run.
            _ => Ok(ShardChoice {
                shard: Shard::ALL,
                origin: String::new(),
            }),
        },
    }
}

fn slurm_shard(
    env: &EngineEnv,
    count: Option<(usize, String)>,
) -> Result<ShardChoice, CampaignError> {
    let id = env.required(SLURM_TASK_ID, "a Slurm array task")?;
    if let Some((count, named)) = count {
        if id == 0 || id > count {
            return Err(engine(format!(
                "{SLURM_TASK_ID}={id} is outside shards 1..={count} ({named}): with a shard count given, the array index is the shard number (sbatch --array=1-{count})"
            )));
        }
        return Ok(ShardChoice {
            shard: Shard { index: id, count },
            origin: format!("{SLURM_TASK_ID}={id}, {named}"),
        });
    }
    let why = "set by Slurm in every array task";
    let task_count = env.required(SLURM_TASK_COUNT, why)?;
    let min = env.required(SLURM_TASK_MIN, why)?;
    if let Some(step) = env.number(SLURM_TASK_STEP)? {
        if step != 1 {
            return Err(engine(format!(
                "{SLURM_TASK_STEP}={step}: a stepped array is refused (shard = task id - {SLURM_TASK_MIN} + 1 needs consecutive ids); submit --array=MIN-MAX, or give the shard count (--shard-count or {SHARD_COUNT}) to use the ids as shard numbers"
            )));
        }
    }
    if let Some(max) = env.number(SLURM_TASK_MAX)? {
        if max < min || max - min + 1 != task_count {
            return Err(engine(format!(
                "a sparse array is refused: {SLURM_TASK_MIN}={min}, {SLURM_TASK_MAX}={max} but {SLURM_TASK_COUNT}={task_count}; submit --array={min}-{max}, or give the shard count (--shard-count or {SHARD_COUNT}) to use the ids as shard numbers"
            )));
        }
    }
    if task_count == 0 {
        return Err(engine(format!(
            "{SLURM_TASK_COUNT}=0: a campaign needs at least 1 shard"
        )));
    }
    if id < min || id - min >= task_count {
        return Err(engine(format!(
            "{SLURM_TASK_ID}={id} is outside the array {min}-{} ({SLURM_TASK_MIN}={min}, {SLURM_TASK_COUNT}={task_count})",
            min + task_count - 1
        )));
    }
    Ok(ShardChoice {
        shard: Shard {
            index: id - min + 1,
            count: task_count,
        },
        origin: format!("{SLURM_TASK_ID}={id} of {min}-{}", min + task_count - 1),
    })
}

fn kubernetes_shard(
    env: &EngineEnv,
    count: Option<(usize, String)>,
) -> Result<ShardChoice, CampaignError> {
    let index = env.required(K8S_COMPLETION_INDEX, "a Kubernetes Indexed Job")?;
    let Some((count, named)) = count else {
        return Err(engine(format!(
            "{K8S_COMPLETION_INDEX}={index} needs the Job's completions as --shard-count N or {SHARD_COUNT}=N"
        )));
    };
    if index >= count {
        return Err(engine(format!(
            "{K8S_COMPLETION_INDEX}={index} is outside the completion indices 0..={} ({named})",
            count - 1
        )));
    }
    Ok(ShardChoice {
        shard: Shard {
            index: index + 1,
            count,
        },
        origin: format!("{K8S_COMPLETION_INDEX}={index}, {named}"),
    })
}

/// What limits the CPUs this process may use, as read from the system.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CpuFacts {
    /// The tightest cgroup CPU quota on the way from this process's cgroup to the root, in CPUs
    /// (quota / period), with the file that set it.
    pub cgroup_quota: Option<(f64, PathBuf)>,
    /// CPUs in the affinity mask (`Cpus_allowed_list`, as `taskset` or Slurm's task/affinity
    /// set it), with the list as written.
    pub affinity: Option<(usize, String)>,
}

/// The worker threads a campaign uses by default, and why that many.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuGrant {
    pub cpus: usize,
    pub origin: String,
}

/// The CPUs granted: the smallest of `SLURM_CPUS_PER_TASK`, the cgroup quota (rounded down: a
/// thread more than the quota is throttled, not faster; at least 1) and the affinity mask;
/// `fallback` (the machine's cores) when none is known.
pub fn granted_cpus(
    env: &EngineEnv,
    facts: &CpuFacts,
    fallback: usize,
) -> Result<CpuGrant, CampaignError> {
    let mut limits: Vec<CpuGrant> = Vec::new();
    if let Some(cpus) = env.number(SLURM_CPUS_PER_TASK)? {
        if cpus == 0 {
            return Err(engine(format!("{SLURM_CPUS_PER_TASK}=0: no CPU granted")));
        }
        limits.push(CpuGrant {
            cpus,
            origin: format!("{SLURM_CPUS_PER_TASK}={cpus}"),
        });
    }
    if let Some((quota, file)) = &facts.cgroup_quota {
        limits.push(CpuGrant {
            cpus: (quota.floor() as usize).max(1),
            origin: format!("cgroup CPU quota {quota} ({})", file.display()),
        });
    }
    if let Some((cpus, list)) = &facts.affinity {
        limits.push(CpuGrant {
            cpus: (*cpus).max(1),
            origin: format!("CPU affinity {list}"),
        });
    }
    Ok(limits
        .into_iter()
        .min_by_key(|grant| grant.cpus)
        .unwrap_or_else(|| CpuGrant {
            cpus: fallback.max(1),
            origin: "the machine's cores".to_string(),
        }))
}

/// CPUs in a cgroup v2 `cpu.max` (`"200000 100000"`); `None` for `"max ..."` (no quota).
pub fn parse_cpu_max(text: &str) -> Option<f64> {
    let mut fields = text.split_whitespace();
    let quota = fields.next()?;
    let period: f64 = fields.next().map_or(Some(100_000.0), |p| p.parse().ok())?;
    quota_cpus(quota.parse().ok()?, period)
}

/// CPUs in cgroup v1 `cpu.cfs_quota_us` / `cpu.cfs_period_us`; a quota of -1 is no quota.
pub fn parse_cfs(quota_us: &str, period_us: &str) -> Option<f64> {
    let quota: f64 = quota_us.trim().parse().ok()?;
    quota_cpus(quota, period_us.trim().parse().ok()?)
}

fn quota_cpus(quota: f64, period: f64) -> Option<f64> {
    (quota > 0.0 && period > 0.0).then(|| quota / period)
}

/// CPUs in a `Cpus_allowed_list` value (`"0-3,8,10-11"`).
pub fn parse_cpu_list(list: &str) -> Option<usize> {
    let mut cpus = 0;
    for range in list.trim().split(',').filter(|range| !range.is_empty()) {
        let (first, last) = match range.split_once('-') {
            Some((first, last)) => (first.parse::<usize>().ok()?, last.parse::<usize>().ok()?),
            None => {
                let cpu = range.parse::<usize>().ok()?;
                (cpu, cpu)
            }
        };
        cpus += last.checked_sub(first)? + 1;
    }
    (cpus > 0).then_some(cpus)
}

/// The directories holding this process's CPU controller, leaf first, from `/proc/self/cgroup`
/// and `/proc/self/mountinfo`: `(true, dir)` for cgroup v2, `(false, dir)` for v1's `cpu`.
pub fn cpu_cgroup_dirs(proc_cgroup: &str, mountinfo: &str) -> Vec<(bool, PathBuf)> {
    let mut dirs = Vec::new();
    for line in proc_cgroup.lines() {
        let mut fields = line.splitn(3, ':');
        let (Some(_), Some(controllers), Some(path)) =
            (fields.next(), fields.next(), fields.next())
        else {
            continue;
        };
        let v2 = controllers.is_empty();
        if !v2 && !controllers.split(',').any(|c| c == "cpu") {
            continue;
        }
        if let Some((mount_root, mount_point)) = cgroup_mount(mountinfo, v2) {
            // The path is relative to the hierarchy's root; the mount may show only a subtree.
            let relative = Path::new(path)
                .strip_prefix(&mount_root)
                .unwrap_or_else(|_| Path::new(""));
            let mut dir = mount_point.join(relative);
            loop {
                dirs.push((v2, dir.clone()));
                if dir == mount_point || !dir.pop() {
                    break;
                }
            }
        }
    }
    dirs
}

/// `(root, mount point)` of the cgroup2 mount, or of the v1 mount that holds `cpu`.
fn cgroup_mount(mountinfo: &str, v2: bool) -> Option<(PathBuf, PathBuf)> {
    mountinfo.lines().find_map(|line| {
        // "ID PARENT MAJ:MIN ROOT MOUNTPOINT OPTIONS [OPTIONAL...] - FSTYPE SOURCE SUPER"
        let (left, right) = line.split_once(" - ")?;
        let left: Vec<&str> = left.split(' ').collect();
        let right: Vec<&str> = right.split(' ').collect();
        let fstype = *right.first()?;
        let super_options = right.get(2).copied().unwrap_or_default();
        let wanted = if v2 {
            fstype == "cgroup2"
        } else {
            fstype == "cgroup" && super_options.split(',').any(|option| option == "cpu")
        };
        if !wanted {
            return None;
        }
        Some((PathBuf::from(left.get(3)?), PathBuf::from(left.get(4)?)))
    })
}

impl CpuFacts {
    /// Reads the cgroup quota and the affinity of this process (Linux; elsewhere nothing).
    pub fn read() -> Self {
        Self::read_with(|path| std::fs::read_to_string(path).ok())
    }

    /// As `read`, through any file reader (a test's fake file system).
    pub fn read_with(read: impl Fn(&Path) -> Option<String>) -> Self {
        let cgroup_quota = match (
            read(Path::new("/proc/self/cgroup")),
            read(Path::new("/proc/self/mountinfo")),
        ) {
            (Some(cgroup), Some(mountinfo)) => cpu_cgroup_dirs(&cgroup, &mountinfo)
                .into_iter()
                .filter_map(|(v2, dir)| {
                    let (quota, file) = if v2 {
                        let file = dir.join("cpu.max");
                        (parse_cpu_max(&read(&file)?)?, file)
                    } else {
                        let file = dir.join("cpu.cfs_quota_us");
                        let period = read(&dir.join("cpu.cfs_period_us"))?;
                        (parse_cfs(&read(&file)?, &period)?, file)
                    };
                    Some((quota, file))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0)),
            _ => None,
        };
        let affinity = read(Path::new("/proc/self/status")).and_then(|status| {
            let list = status
                .lines()
                .find_map(|line| line.strip_prefix("Cpus_allowed_list:"))?
                .trim()
                .to_string();
            Some((parse_cpu_list(&list)?, list))
        });
        CpuFacts {
            cgroup_quota,
            affinity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> EngineEnv {
        let table: BTreeMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        EngineEnv::from_lookup(|name| table.get(name).cloned())
    }

    fn slurm(id: &str, count: &str, min: &str, max: &str, step: &str) -> EngineEnv {
        env(&[
            (SLURM_TASK_ID, id),
            (SLURM_TASK_COUNT, count),
            (SLURM_TASK_MIN, min),
            (SLURM_TASK_MAX, max),
            (SLURM_TASK_STEP, step),
        ])
    }

    fn shard(choice: Result<ShardChoice, CampaignError>) -> Shard {
        choice.expect("a shard").shard
    }

    fn error(choice: Result<ShardChoice, CampaignError>) -> String {
        choice.expect_err("refused").to_string()
    }

    #[test]
    fn slurm_arrays_map_to_shards() {
        // --array=1-4 and --array=0-3 both give shards 1..=4.
        assert_eq!(
            shard(choose_shard(None, None, &slurm("3", "4", "1", "4", "1"))),
            Shard { index: 3, count: 4 }
        );
        assert_eq!(
            shard(choose_shard(None, None, &slurm("0", "4", "0", "3", "1"))),
            Shard { index: 1, count: 4 }
        );
        // Values Slurm 22.05 sets for --array=0-6:3 and --array=1,3,4.
        let stepped = error(choose_shard(None, None, &slurm("3", "3", "0", "6", "3")));
        assert!(stepped.contains("SLURM_ARRAY_TASK_STEP=3") && stepped.contains("stepped"));
        let sparse = error(choose_shard(None, None, &slurm("3", "3", "1", "4", "1")));
        assert!(sparse.contains("sparse") && sparse.contains("SLURM_ARRAY_TASK_MAX=4"));
        let outside = error(choose_shard(None, None, &slurm("9", "4", "1", "4", "1")));
        assert!(outside.contains("SLURM_ARRAY_TASK_ID=9"), "{outside}");
        let zero = error(choose_shard(None, None, &slurm("0", "0", "0", "", "")));
        assert!(zero.contains("SLURM_ARRAY_TASK_COUNT=0"), "{zero}");
        let junk = error(choose_shard(None, None, &slurm("x", "4", "1", "4", "1")));
        assert!(junk.contains("SLURM_ARRAY_TASK_ID=x: not a whole number"));
    }

    #[test]
    fn a_resubmitted_slurm_task_keeps_its_shard_with_a_count() {
        // `sbatch --array=3` of a 4-shard campaign: Slurm says 1 task from 3 to 3.
        let mut resubmitted = slurm("3", "1", "3", "3", "1");
        assert_eq!(
            shard(choose_shard(None, None, &resubmitted)),
            Shard { index: 1, count: 1 },
            "without a count the array is the whole campaign"
        );
        assert_eq!(
            shard(choose_shard(None, Some(4), &resubmitted)),
            Shard { index: 3, count: 4 }
        );
        resubmitted.values.insert(SHARD_COUNT, "4".to_string());
        assert_eq!(
            shard(choose_shard(None, None, &resubmitted)),
            Shard { index: 3, count: 4 }
        );
        let outside = error(choose_shard(None, Some(2), &resubmitted));
        assert!(
            outside.contains("SLURM_ARRAY_TASK_ID=3 is outside shards 1..=2 (--shard-count 2)"),
            "{outside}"
        );
        let zero = error(choose_shard(None, Some(0), &resubmitted));
        assert!(zero.contains("--shard-count 0"), "{zero}");
    }

    #[test]
    fn kubernetes_indices_need_the_count() {
        let pod = env(&[(K8S_COMPLETION_INDEX, "0"), (SHARD_COUNT, "4")]);
        assert_eq!(
            shard(choose_shard(None, None, &pod)),
            Shard { index: 1, count: 4 }
        );
        let last = env(&[(K8S_COMPLETION_INDEX, "3")]);
        assert_eq!(
            shard(choose_shard(None, Some(4), &last)),
            Shard { index: 4, count: 4 }
        );
        let outside = error(choose_shard(
            None,
            Some(4),
            &env(&[(K8S_COMPLETION_INDEX, "4")]),
        ));
        assert!(
            outside.contains("JOB_COMPLETION_INDEX=4 is outside"),
            "{outside}"
        );
        let no_count = error(choose_shard(None, None, &last));
        assert!(no_count.contains("AUVPILOT_SHARD_COUNT"), "{no_count}");
        let zero = error(choose_shard(
            None,
            None,
            &env(&[(K8S_COMPLETION_INDEX, "0"), (SHARD_COUNT, "0")]),
        ));
        assert!(zero.contains("AUVPILOT_SHARD_COUNT=0"), "{zero}");
    }

    #[test]
    fn the_command_line_wins_and_nothing_means_everything() {
        let pod = env(&[(K8S_COMPLETION_INDEX, "2"), (SHARD_COUNT, "4")]);
        assert_eq!(
            shard(choose_shard(Some("1/2"), None, &pod)),
            Shard { index: 1, count: 2 }
        );
        assert!(error(choose_shard(Some("1/2"), Some(2), &pod)).contains("--shard-count 2"));
        assert_eq!(shard(choose_shard(None, None, &env(&[]))), Shard::ALL);
        // A count left in the shell does not shard a local run; a count on the command line
        // without an index is a mistake.
        assert_eq!(
            shard(choose_shard(None, None, &env(&[(SHARD_COUNT, "4")]))),
            Shard::ALL
        );
        assert!(error(choose_shard(None, Some(4), &env(&[]))).contains("--shard-count 4"));
        let both = env(&[(K8S_COMPLETION_INDEX, "2"), (SLURM_TASK_ID, "2")]);
        assert!(error(choose_shard(None, Some(4), &both)).contains("both"));
    }

    #[test]
    fn cpus_come_from_the_tightest_grant() {
        let facts = CpuFacts {
            cgroup_quota: Some((1.5, PathBuf::from("/sys/fs/cgroup/cpu.max"))),
            affinity: Some((4, "0-3".to_string())),
        };
        let grant = granted_cpus(&env(&[]), &facts, 8).unwrap();
        assert_eq!(grant.cpus, 1);
        assert!(
            grant.origin.contains("cgroup CPU quota 1.5"),
            "{}",
            grant.origin
        );
        let slurm = env(&[(SLURM_CPUS_PER_TASK, "2")]);
        let no_quota = CpuFacts {
            cgroup_quota: None,
            ..facts.clone()
        };
        assert_eq!(
            granted_cpus(&slurm, &no_quota, 8).unwrap(),
            CpuGrant {
                cpus: 2,
                origin: "SLURM_CPUS_PER_TASK=2".to_string()
            }
        );
        assert_eq!(granted_cpus(&env(&[]), &no_quota, 8).unwrap().cpus, 4);
        assert_eq!(
            granted_cpus(&env(&[]), &CpuFacts::default(), 8)
                .unwrap()
                .cpus,
            8
        );
        let bad = env(&[(SLURM_CPUS_PER_TASK, "two")]);
        assert!(granted_cpus(&bad, &no_quota, 8)
            .unwrap_err()
            .to_string()
            .contains("SLURM_CPUS_PER_TASK=two"));
    }

    #[test]
    fn quota_and_affinity_files_parse() {
        assert_eq!(parse_cpu_max("200000 100000\n"), Some(2.0));
        assert_eq!(parse_cpu_max("max 100000\n"), None);
        assert_eq!(parse_cfs("50000\n", "100000\n"), Some(0.5));
        assert_eq!(parse_cfs("-1\n", "100000\n"), None);
        assert_eq!(parse_cpu_list("0-3,8,10-11"), Some(7));
        assert_eq!(parse_cpu_list("0"), Some(1));
        assert_eq!(parse_cpu_list("3-1"), None);
    }

    #[test]
    fn the_quota_is_read_up_the_cgroup_tree() {
        // A Kubernetes pod on cgroup v2: the container's cgroup has no quota, the pod's has
        // two CPUs; the machine's root has none.
        let files: BTreeMap<&str, &str> = [
            ("/proc/self/cgroup", "0::/kubepods/pod1/ctr\n"),
            (
                "/proc/self/mountinfo",
                "24 1 0:21 / /proc rw - proc proc rw\n30 25 0:26 / /sys/fs/cgroup rw,nosuid - cgroup2 cgroup2 rw\n",
            ),
            ("/sys/fs/cgroup/kubepods/pod1/ctr/cpu.max", "max 100000\n"),
            ("/sys/fs/cgroup/kubepods/pod1/cpu.max", "200000 100000\n"),
            ("/proc/self/status", "Name:\tx\nCpus_allowed_list:\t0-7\n"),
        ]
        .into_iter()
        .collect();
        let facts = CpuFacts::read_with(|path| files.get(path.to_str()?).map(|s| s.to_string()));
        assert_eq!(
            facts.cgroup_quota,
            Some((2.0, PathBuf::from("/sys/fs/cgroup/kubepods/pod1/cpu.max")))
        );
        assert_eq!(facts.affinity, Some((8, "0-7".to_string())));
        // cgroup v1 (this machine's kind): the cpu controller's own hierarchy.
        let v1 = cpu_cgroup_dirs(
            "4:memory:/x\n1:cpu,cpuacct:/slurm/job7\n0::/\n",
            "33 25 0:29 / /sys/fs/cgroup/cpu,cpuacct rw - cgroup cgroup rw,cpu,cpuacct\n",
        );
        assert_eq!(
            v1,
            vec![
                (
                    false,
                    PathBuf::from("/sys/fs/cgroup/cpu,cpuacct/slurm/job7")
                ),
                (false, PathBuf::from("/sys/fs/cgroup/cpu,cpuacct/slurm")),
                (false, PathBuf::from("/sys/fs/cgroup/cpu,cpuacct")),
            ]
        );
    }
}
