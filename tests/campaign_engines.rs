//! Campaigns under batch engines, through the real binary: the Kubernetes manifests in
//! deploy/k8s/ parsed and played (each index's pod as the Job would start it, then the merge
//! Job's command), the engines' variables that cannot make a shard refused with their names, and
//! `merge DIR` refusing parts that do not belong together.

mod common;

use std::path::Path;
use std::process::Output;

use serde_json::Value;

/// 2 controllers x 2 loss rates x 2 seeds = 8 short runs.
const EIGHT: &str =
    "controller = [\"dlasmc\", \"ci-dlasmc\"]\nsample_loss_rate = [0.0, 0.2]\nseed = [1, 2]\n";

fn manifests(file: &str) -> Vec<Value> {
    let path = common::root().join("deploy/k8s").join(file);
    let text = std::fs::read_to_string(&path).expect("the manifest");
    serde_yaml_ng::Deserializer::from_str(&text)
        .map(|document| {
            serde::Deserialize::deserialize(document)
                .unwrap_or_else(|error| panic!("{}: {error}", path.display()))
        })
        .collect()
}

fn of_kind<'a>(documents: &'a [Value], kind: &str) -> Vec<&'a Value> {
    documents
        .iter()
        .filter(|document| document["kind"] == kind)
        .collect()
}

fn strings(value: &Value) -> Vec<String> {
    value
        .as_array()
        .unwrap_or_else(|| panic!("a list: {value}"))
        .iter()
        .map(|item| item.as_str().expect("a string").to_string())
        .collect()
}

fn after<'a>(args: &'a [String], flag: &str) -> &'a str {
    let at = args
        .iter()
        .position(|arg| arg == flag)
        .unwrap_or_else(|| panic!("{flag} in {args:?}"));
    &args[at + 1]
}

/// The one volume mount and its claim: `(mount path, claim name)`.
fn results_volume(pod: &Value) -> (String, String) {
    let mounts = pod["containers"][0]["volumeMounts"]
        .as_array()
        .expect("volume mounts");
    assert_eq!(mounts.len(), 1, "{mounts:?}");
    let name = &mounts[0]["name"];
    let volume = pod["volumes"]
        .as_array()
        .expect("volumes")
        .iter()
        .find(|volume| &volume["name"] == name)
        .expect("the mounted volume");
    (
        mounts[0]["mountPath"]
            .as_str()
            .expect("mountPath")
            .to_string(),
        volume["persistentVolumeClaim"]["claimName"]
            .as_str()
            .expect("a claim: the parts must outlive the pods")
            .to_string(),
    )
}

fn ok(output: Output) -> Output {
    assert!(
        output.status.success(),
        "exit {:?}\nstderr:\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn fails(output: Output) -> String {
    assert!(!output.status.success(), "should fail: {output:?}");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// The summary.csv of the whole campaign, run unsharded into `dir/whole`.
fn unsharded_csv(campaign: &Path, dir: &Path) -> Vec<u8> {
    let whole = dir.join("whole");
    ok(common::campaign_command()
        .arg(campaign)
        .args(["--out", s(&whole), "--no-figure"])
        .output()
        .expect("run unsharded"));
    std::fs::read(whole.join("summary.csv")).expect("the unsharded summary.csv")
}

fn s(path: &Path) -> &str {
    path.to_str().expect("UTF-8 paths")
}

/// The merge Job's init container run as its pod would (bash, its command and env), against a
/// stand-in `kubectl` that answers `get job` with the Job's true `conditions`: its stdout, once
/// it exited 0 (it must: the merge runs after it whatever the Job did).
fn play_wait(init: &Value, conditions: &str, limit_s: &str) -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    let kubectl = dir.path().join("kubectl");
    std::fs::write(
        &kubectl,
        "#!/bin/sh\necho \"$@\" >> \"$KUBECTL_CALLS\"\nprintf '%s' \"$CONDITIONS\"\n",
    )
    .expect("the stand-in kubectl");
    std::fs::set_permissions(
        &kubectl,
        std::os::unix::fs::PermissionsExt::from_mode(0o755),
    )
    .expect("chmod");
    let calls = dir.path().join("calls");
    let mut argv = strings(&init["command"]);
    argv.extend(strings(&init["args"]));
    let mut command = std::process::Command::new(&argv[0]);
    command.args(&argv[1..]);
    for var in init["env"].as_array().expect("env") {
        let (name, value) = (var["name"].as_str(), var["value"].as_str());
        command.env(name.expect("a name"), value.expect("a value"));
    }
    let path = format!(
        "{}:{}",
        dir.path().display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut child = command
        .env("PATH", path)
        .env("WAIT_LIMIT_S", limit_s)
        .env("POLL_S", "1")
        .env("CONDITIONS", conditions)
        .env("KUBECTL_CALLS", &calls)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("run the wait");
    // A wait that does not end by itself is the failure this checks for: stop it.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while child.try_wait().expect("wait").is_none() {
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the wait for {conditions:?} did not end within 30 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let output = ok(child.wait_with_output().expect("its output"));
    let asked = std::fs::read_to_string(&calls).expect("kubectl was called");
    assert!(asked.starts_with("get job "), "{asked}");
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// The wait asks for `job_name` and ends when it is complete, at once when it failed for good
/// (so that the merge names the missing shards), and after its limit otherwise.
fn the_wait_ends_on_complete_failed_or_the_limit(init: &Value, job_name: &str) {
    let env = init["env"].as_array().expect("env");
    let value_of = |name: &str| {
        env.iter()
            .find(|var| var["name"] == name)
            .unwrap_or_else(|| panic!("{name} in {env:?}"))["value"]
            .as_str()
            .expect("a string value")
            .to_string()
    };
    assert_eq!(value_of("CAMPAIGN_JOB"), job_name);
    let limit_s: u64 = value_of("WAIT_LIMIT_S").parse().expect("seconds");
    assert!((3600..=48 * 3600).contains(&limit_s), "{limit_s}");
    let done = play_wait(init, "Complete ", "100000");
    assert!(done.contains("complete: merging"), "{done}");
    let failed = play_wait(init, "FailureTarget Failed ", "100000");
    assert!(failed.contains("failed: merging what finished"), "{failed}");
    let running = play_wait(init, "", "1");
    assert!(running.contains("not finished after 1 s"), "{running}");
}

#[test]
fn the_kubernetes_manifests_run_each_index_and_merge_into_the_unsharded_table() {
    let campaign_docs = manifests("campaign-job.yaml");
    let merge_docs = manifests("merge-job.yaml");
    let job = of_kind(&campaign_docs, "Job")[0];
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"], "Indexed");
    let completions = spec["completions"].as_u64().expect("completions") as usize;
    let parallelism = spec["parallelism"].as_u64().expect("parallelism") as usize;
    assert!(completions >= 2 && (1..=completions).contains(&parallelism));
    let pod = &spec["template"]["spec"];
    assert_eq!(pod["restartPolicy"], "Never");
    let container = &pod["containers"][0];
    let env = container["env"].as_array().expect("env");
    let count = env
        .iter()
        .find(|var| var["name"] == "AUVPILOT_SHARD_COUNT")
        .expect("AUVPILOT_SHARD_COUNT")["value"]
        .as_str()
        .expect("a string value");
    assert_eq!(
        count,
        completions.to_string(),
        "the count is the completions"
    );
    assert!(
        container["resources"]["limits"]["cpu"].is_string(),
        "a CPU limit sizes --jobs"
    );
    let command = strings(&container["command"]);
    assert_eq!(&command[..2], ["auvpilot", "campaign"]);
    let out = after(&command, "--out").to_string();
    let (mount, claim) = results_volume(pod);
    assert!(
        out.starts_with(&format!("{mount}/")),
        "{out} is on the volume at {mount}"
    );
    let pvc = of_kind(&campaign_docs, "PersistentVolumeClaim")[0];
    assert_eq!(pvc["metadata"]["name"], claim.as_str());
    assert!(strings(&pvc["spec"]["accessModes"]).contains(&"ReadWriteMany".to_string()));
    // The campaign file is one of the repository's, copied into the image.
    let campaign_in_image = &command[2];
    let in_repo = campaign_in_image
        .strip_prefix("/opt/auvpilot/")
        .expect("the image's missions");
    assert!(common::root().join(in_repo).is_file(), "{in_repo}");
    let dockerfile = std::fs::read_to_string(common::root().join("deploy/k8s/Dockerfile"))
        .expect("the Dockerfile");
    // The missions name their vehicle as ../sim/vehicles/...: the image keeps that layout.
    assert!(dockerfile.contains("COPY missions /opt/auvpilot/missions"));
    assert!(dockerfile.contains("COPY sim/vehicles /opt/auvpilot/sim/vehicles"));

    // The merge waits for the Indexed Job, on the same volume, with the rights to watch it.
    let merge = of_kind(&merge_docs, "Job")[0];
    let merge_pod = &merge["spec"]["template"]["spec"];
    let job_name = job["metadata"]["name"].as_str().expect("the Job's name");
    the_wait_ends_on_complete_failed_or_the_limit(&merge_pod["initContainers"][0], job_name);
    assert_eq!(results_volume(merge_pod), (mount.clone(), claim.clone()));
    let account = merge_pod["serviceAccountName"]
        .as_str()
        .expect("a service account");
    let binding = of_kind(&merge_docs, "RoleBinding")[0];
    assert_eq!(binding["subjects"][0]["name"], account);
    let role = of_kind(&merge_docs, "Role")[0];
    assert_eq!(binding["roleRef"]["name"], role["metadata"]["name"]);
    let rule = &role["rules"][0];
    assert!(strings(&rule["resources"]).contains(&"jobs".to_string()));
    assert!(strings(&rule["verbs"]).contains(&"watch".to_string()));
    let merge_command = strings(&merge_pod["containers"][0]["command"]);
    assert_eq!(
        merge_command,
        [
            "auvpilot",
            "campaign",
            "merge",
            out.as_str(),
            "--out",
            out.as_str()
        ]
    );
    assert_eq!(merge_pod["containers"][0]["image"], container["image"]);

    // Play it: each pod as the Job starts it (its index, the manifest's env and command, the
    // volume at a temporary directory, a short campaign in place of the image's), then the merge.
    let dir = tempfile::tempdir().expect("tempdir");
    let volume = dir.path().join("volume");
    let local = |path: &str| {
        volume.join(
            path.strip_prefix(&format!("{mount}/"))
                .expect("on the volume"),
        )
    };
    let campaign = common::write_short_campaign(dir.path(), "k8s", None, EIGHT);
    for index in 0..completions {
        // The image's campaign file and the volume's paths, here.
        let mut args: Vec<String> = command[3..].to_vec();
        for arg in &mut args {
            if *arg == out {
                *arg = s(&local(&out)).to_string();
            }
        }
        let mut pod_command = common::campaign_command();
        pod_command
            .arg(&campaign)
            .args(&args)
            .env("JOB_COMPLETION_INDEX", index.to_string());
        for var in env {
            pod_command.env(
                var["name"].as_str().unwrap(),
                var["value"].as_str().unwrap(),
            );
        }
        let output = ok(pod_command.output().expect("run the pod's command"));
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains(&format!(
                "(shard {}/{completions} of 8 runs, from JOB_COMPLETION_INDEX={index}, AUVPILOT_SHARD_COUNT={completions})",
                index + 1
            )),
            "{stderr}"
        );
    }
    ok(common::campaign_command()
        .args(["merge", s(&local(&out)), "--out", s(&local(&out))])
        .output()
        .expect("run the merge"));
    assert!(
        unsharded_csv(&campaign, dir.path())
            == std::fs::read(local(&out).join("summary.csv")).unwrap(),
        "the merged pods' summary.csv differs from the unsharded one"
    );
}

fn run_with_env(campaign: &Path, out: &Path, args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut command = common::campaign_command();
    command.arg(campaign).args(["--out", s(out)]).args(args);
    for (name, value) in env {
        command.env(name, value);
    }
    command.output().expect("run auvpilot")
}

/// Command-line arguments, engine variables, and the message they must give.
type RefusedCase = (
    &'static [&'static str],
    &'static [(&'static str, &'static str)],
    &'static str,
);

#[test]
fn engine_variables_that_make_no_shard_are_refused_by_name() {
    let dir = tempfile::tempdir().expect("tempdir");
    let campaign = common::write_short_campaign(dir.path(), "bad", None, "seed = [1, 2]");
    let out = dir.path().join("out");
    let cases: [RefusedCase; 7] = [
        (
            &[],
            &[("JOB_COMPLETION_INDEX", "4"), ("AUVPILOT_SHARD_COUNT", "4")],
            "JOB_COMPLETION_INDEX=4 is outside the completion indices 0..=3 (AUVPILOT_SHARD_COUNT=4)",
        ),
        (
            &["--shard-count", "4"],
            &[("SLURM_ARRAY_TASK_ID", "5")],
            "SLURM_ARRAY_TASK_ID=5 is outside shards 1..=4 (--shard-count 4)",
        ),
        (
            &["--shard-count", "0"],
            &[("JOB_COMPLETION_INDEX", "0")],
            "--shard-count 0: a campaign needs at least 1 shard",
        ),
        (
            &[],
            &[("JOB_COMPLETION_INDEX", "0"), ("AUVPILOT_SHARD_COUNT", "0")],
            "AUVPILOT_SHARD_COUNT=0: a campaign needs at least 1 shard",
        ),
        (
            &[],
            &[("JOB_COMPLETION_INDEX", "1")],
            "JOB_COMPLETION_INDEX=1 needs the Job's completions",
        ),
        // What Slurm sets for --array=0-6:3 and --array=1,3,4.
        (
            &[],
            &[
                ("SLURM_ARRAY_TASK_ID", "3"),
                ("SLURM_ARRAY_TASK_COUNT", "3"),
                ("SLURM_ARRAY_TASK_MIN", "0"),
                ("SLURM_ARRAY_TASK_MAX", "6"),
                ("SLURM_ARRAY_TASK_STEP", "3"),
            ],
            "SLURM_ARRAY_TASK_STEP=3: a stepped array is refused",
        ),
        (
            &[],
            &[
                ("SLURM_ARRAY_TASK_ID", "3"),
                ("SLURM_ARRAY_TASK_COUNT", "3"),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_MAX", "4"),
                ("SLURM_ARRAY_TASK_STEP", "1"),
            ],
            "a sparse array is refused: SLURM_ARRAY_TASK_MIN=1, SLURM_ARRAY_TASK_MAX=4 but SLURM_ARRAY_TASK_COUNT=3",
        ),
    ];
    for (args, env, expected) in cases {
        let stderr = fails(run_with_env(&campaign, &out, args, env));
        assert!(
            stderr.contains(expected),
            "{env:?}: {expected:?} not in\n{stderr}"
        );
        assert!(!out.exists(), "{env:?}: nothing written");
    }
    // The Slurm CPUs are the default thread count, --jobs wins over them.
    let slurm = [
        ("SLURM_ARRAY_TASK_ID", "2"),
        ("SLURM_ARRAY_TASK_COUNT", "2"),
        ("SLURM_ARRAY_TASK_MIN", "1"),
        ("SLURM_ARRAY_TASK_MAX", "2"),
        ("SLURM_CPUS_PER_TASK", "1"),
    ];
    let output = ok(run_with_env(&campaign, &out, &[], &slurm));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("1 runs (shard 2/2 of 2 runs, from SLURM_ARRAY_TASK_ID=2 of 1-2) on 1 threads (SLURM_CPUS_PER_TASK=1)"),
        "{stderr}"
    );
    assert!(out.join("part-2-of-2.json").is_file());
    let output = ok(run_with_env(&campaign, &out, &["--jobs", "2"], &slurm));
    assert!(String::from_utf8_lossy(&output.stderr).contains("on 2 threads (--jobs)"));
}

fn part(campaign: &Path, out: &Path, shard: &str) {
    ok(common::campaign_command()
        .arg(campaign)
        .args(["--out", s(out), "--shard", shard])
        .output()
        .expect("run a shard"));
}

fn merge_dir(dir: &Path) -> Output {
    common::campaign_command()
        .args(["merge", s(dir), "--out", s(&dir.join("merged"))])
        .output()
        .expect("run the merge")
}

#[test]
fn merge_dir_refuses_parts_of_another_campaign_or_an_older_scenario_and_takes_a_rerun() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(&scenario, common::paper_text()).expect("write the scenario");
    let campaign = common::write_short_campaign(dir.path(), "one", Some(&scenario), EIGHT);
    let other = common::write_short_campaign(dir.path(), "two", Some(&scenario), EIGHT);

    // Another campaign's part in the directory.
    let mixed = dir.path().join("mixed");
    part(&campaign, &mixed, "1/2");
    part(&other, &mixed, "2/2");
    let stderr = fails(merge_dir(&mixed));
    assert!(
        stderr.contains("part-2-of-2.json: campaign \"two\" is not campaign \"one\" of")
            && stderr.contains("part-1-of-2.json")
            && stderr.contains("two different campaigns"),
        "{stderr}"
    );

    // A part run before the scenario file changed.
    let stale = dir.path().join("stale");
    let an_hour_ago = std::time::SystemTime::now() - std::time::Duration::from_secs(3600);
    std::fs::File::options()
        .write(true)
        .open(&scenario)
        .and_then(|file| file.set_modified(an_hour_ago))
        .expect("date the scenario back");
    part(&campaign, &stale, "1/2");
    let edited = common::paper_text().replace("duration_s = 600.0", "duration_s = 599.0");
    assert_ne!(
        edited,
        common::paper_text(),
        "the edit changes the scenario"
    );
    std::fs::write(&scenario, edited).expect("edit the scenario");
    part(&campaign, &stale, "2/2");
    let stderr = fails(merge_dir(&stale));
    let first = stale.join("part-1-of-2.json");
    assert!(
        stderr.contains(&format!(
            "run from another version of the scenario file {}",
            scenario.display()
        )) && stderr.contains(&format!("{} (shard 1/2) is the older", first.display())),
        "{stderr}"
    );
    assert!(!stale.join("merged").exists(), "nothing merged");

    // Rerunning the stale shard replaces its part (atomically: no temporary left) and the
    // directory merges into the unsharded table.
    part(&campaign, &stale, "1/2");
    let merged = ok(merge_dir(&stale));
    let names: Vec<String> = std::fs::read_dir(&stale)
        .unwrap()
        .flatten()
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|name| name.starts_with('.')), "{names:?}");
    assert_eq!(
        unsharded_csv(&campaign, dir.path()),
        std::fs::read(stale.join("merged/summary.csv")).unwrap()
    );
    assert!(String::from_utf8_lossy(&merged.stdout).contains("campaign one: 8 runs"));

    // A directory without parts, and a corrupt part, are named.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    assert!(fails(merge_dir(&empty)).contains("no part-I-of-N.json files"));
    std::fs::write(stale.join("part-2-of-2.json"), "{ half a part").unwrap();
    let stderr = fails(merge_dir(&stale));
    assert!(
        stderr.contains("part-2-of-2.json: not a campaign part"),
        "{stderr}"
    );
}

#[test]
fn check_and_the_submit_script_refuse_a_bad_campaign_before_anything_is_queued() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = common::write_short_campaign(dir.path(), "good", None, EIGHT);
    let output = ok(common::campaign_command()
        .arg(&good)
        .arg("--check")
        .output()
        .expect("run auvpilot"));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("campaign good: 8 runs, checked"),
        "{stderr}"
    );
    assert!(
        !Path::new("campaign_results/good").exists(),
        "--check runs nothing"
    );

    let bad = common::write_short_campaign(dir.path(), "bad", None, "controller = [\"lqr\"]");
    let submit = common::root().join("deploy/slurm/submit.sh");
    let run_submit = |args: &[&str], campaign: &Path| {
        std::process::Command::new(&submit)
            .args(args)
            .arg(campaign)
            .arg(dir.path().join("out"))
            .env("AUVPILOT", env!("CARGO_BIN_EXE_auvpilot"))
            .output()
            .expect("run submit.sh")
    };
    let stderr = fails(run_submit(&[], &bad));
    assert!(
        stderr.contains("variations.controller[0] = \"lqr\""),
        "{stderr}"
    );
    assert!(!stderr.contains("queued"), "{stderr}");
    let stderr = fails(run_submit(&["--tasks", "0"], &good));
    assert!(
        stderr.contains("--tasks 0: must be a whole number >= 1"),
        "{stderr}"
    );
}
