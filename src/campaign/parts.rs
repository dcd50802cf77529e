//! The shard parts on disk: written atomically (a batch engine kills and retries tasks, and a
//! merge must never read half a part), found in an output directory, and checked against each
//! other with messages that say what to rerun.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::summary::{merge_parts, read_part, CampaignPart};
use super::{CampaignError, Shard};

/// Writes `contents` to a temporary file beside `path`, flushes it to disk and renames it over
/// `path`: a reader sees the old file or the new one, never a partial one, and a task killed
/// mid-write leaves the old file in place. Rerunning a shard replaces its part this way.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<(), CampaignError> {
    let fail = |error| CampaignError::Write {
        path: path.display().to_string(),
        error,
    };
    let name = path
        .file_name()
        .ok_or_else(|| fail(std::io::Error::other("not a file name")))?
        .to_string_lossy();
    // A dot file, so that `find_parts` never takes it for a part.
    let temporary = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut file = std::fs::File::create(&temporary)?;
        file.write_all(contents)?;
        file.sync_all()?;
        std::fs::rename(&temporary, path)
    })();
    if result.is_err() {
        // Best effort: the error that matters is the one returned.
        let _ = std::fs::remove_file(&temporary);
    }
    result.map_err(fail)
}

/// `(index, count)` of a `part-I-of-N.json` file name.
pub fn parse_part_name(name: &str) -> Option<(usize, usize)> {
    let (index, count) = name
        .strip_prefix("part-")?
        .strip_suffix(".json")?
        .split_once("-of-")?;
    let digits = |text: &str| !text.is_empty() && text.bytes().all(|b| b.is_ascii_digit());
    if !digits(index) || !digits(count) {
        return None;
    }
    Some((index.parse().ok()?, count.parse().ok()?))
}

/// The `part-I-of-N.json` files in `dir`, by shard count then index.
pub fn find_parts(dir: &Path) -> Result<Vec<PathBuf>, CampaignError> {
    let io = |error| CampaignError::Io {
        path: dir.display().to_string(),
        error,
    };
    let mut found: Vec<((usize, usize), PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name();
        if let Some((index, count)) = name.to_str().and_then(parse_part_name) {
            found.push(((count, index), entry.path()));
        }
    }
    found.sort();
    Ok(found.into_iter().map(|(_, path)| path).collect())
}

/// Reads the parts named: files as they are, directories as every part found in them.
pub fn read_parts(paths: &[PathBuf]) -> Result<Vec<(PathBuf, CampaignPart)>, CampaignError> {
    let mut files = Vec::new();
    for path in paths {
        if path.is_dir() {
            let found = find_parts(path)?;
            if found.is_empty() {
                return Err(CampaignError::Merge(format!(
                    "{}: no part-I-of-N.json files (`campaign --shard` and the engines' array tasks write them)",
                    path.display()
                )));
            }
            files.extend(found);
        } else {
            files.push(path.clone());
        }
    }
    files
        .into_iter()
        .map(|path| {
            let part = read_part(&path)?;
            Ok((path, part))
        })
        .collect()
}

/// Reads and merges the parts named (files or directories).
pub fn merge_paths(paths: &[PathBuf]) -> Result<CampaignPart, CampaignError> {
    merge_parts(read_parts(paths)?)
}

/// Why `part` does not belong with `first` (read from `first_path`), in the words a user acts
/// on: another campaign, an older scenario file, or a changed campaign file.
pub fn describe_mismatch(part: &CampaignPart, first_path: &Path, first: &CampaignPart) -> String {
    let fingerprints = format!(
        "fingerprint {}, {} in {}",
        part.fingerprint,
        first.fingerprint,
        first_path.display()
    );
    if part.campaign != first.campaign {
        return format!(
            "campaign \"{}\" is not campaign \"{}\" of {}: parts of two different campaigns ({fingerprints}); give each campaign its own output directory",
            part.campaign,
            first.campaign,
            first_path.display()
        );
    }
    let (Some(source), Some(first_source)) = (&part.source, &first.source) else {
        return format!(
            "campaign \"{}\" was run from other files than {} ({fingerprints}); rerun the stale shards",
            part.campaign,
            first_path.display()
        );
    };
    if source.scenario_fingerprint == first_source.scenario_fingerprint {
        return format!(
            "campaign \"{}\" was run from another version of the campaign file {} than {} (its `set` or variations differ; {fingerprints}); rerun the stale shards",
            part.campaign,
            source.campaign_file,
            first_path.display()
        );
    }
    let modified = |time: Option<u64>| time.map_or_else(|| "unknown".to_string(), utc_text);
    let (this_time, first_time) = (
        source.scenario_modified_unix_s,
        first_source.scenario_modified_unix_s,
    );
    let age = match (this_time, first_time) {
        (Some(a), Some(b)) if a < b => format!("this part (shard {}) is the older", part.shard),
        (Some(a), Some(b)) if a > b => format!(
            "{} (shard {}) is the older",
            first_path.display(),
            first.shard
        ),
        _ => "which is older is not known".to_string(),
    };
    format!(
        "run from another version of the scenario file {} (modified {}) than {} (modified {}): {age}; rerun the shards of the older scenario file ({fingerprints})",
        source.scenario_file,
        modified(this_time),
        first_path.display(),
        modified(first_time)
    )
}

/// The error for shards that no part holds: which, and how to run just those again.
pub fn missing_message(campaign: &str, count: usize, missing: &[usize]) -> String {
    let listed = |offset: usize| {
        missing
            .iter()
            .map(|index| (index - offset).to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    let shards: Vec<String> = missing
        .iter()
        .map(|index| Shard {
            index: *index,
            count,
        })
        .map(|shard| shard.to_string())
        .collect();
    format!(
        "missing shard(s) {} of campaign \"{campaign}\": run them again (Slurm: deploy/slurm/submit.sh --tasks {count} --array {} ...; Kubernetes completion indices {}), then merge",
        shards.join(", "),
        listed(0),
        listed(1)
    )
}

/// `2026-12-15 17:26:34 UTC` for seconds since 1970 (the proleptic Gregorian calendar).
pub fn utc_text(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let seconds = unix_s % 86_400;
    // Days to a civil date (Howard Hinnant's algorithm, eras of 400 years from 0000-03-01).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let day_of_era = z.rem_euclid(146_097);
    let year_of_era =
        (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let month_index = (5 * day_of_year + 2) / 153;
    let day = day_of_year - (153 * month_index + 2) / 5 + 1;
    let month = if month_index < 10 {
        month_index + 3
    } else {
        month_index - 9
    };
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02} UTC",
        seconds / 3600,
        seconds / 60 % 60,
        seconds % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn part_names_parse() {
        assert_eq!(parse_part_name("part-3-of-4.json"), Some((3, 4)));
        for other in [
            "runs.json",
            ".part-3-of-4.json.tmp-77",
            "part-3-of-4.json~",
            "part--of-4.json",
            "part-a-of-4.json",
        ] {
            assert_eq!(parse_part_name(other), None, "{other}");
        }
    }

    #[test]
    fn dates_are_utc() {
        assert_eq!(utc_text(0), "1970-01-01 00:00:00 UTC");
        assert_eq!(utc_text(1_797_355_594), "2026-12-15 17:26:34 UTC");
        assert_eq!(utc_text(951_782_400), "2000-02-29 00:00:00 UTC");
    }

    #[test]
    fn atomic_writes_replace_and_leave_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("part-1-of-2.json");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|entry| entry.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        let missing = dir.path().join("no/such/dir/part-1-of-2.json");
        let error = write_atomic(&missing, b"x").unwrap_err().to_string();
        assert!(error.contains("no/such/dir/part-1-of-2.json"), "{error}");
    }

    #[test]
    fn the_missing_message_names_shards_and_indices() {
        let text = missing_message("small", 4, &[2, 3]);
        assert!(text.contains("missing shard(s) 2/4, 3/4"), "{text}");
        assert!(text.contains("--array 2,3"), "{text}");
        assert!(text.contains("completion indices 1,2"), "{text}");
    }
}
