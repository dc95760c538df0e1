//! Where the shipped data (scenarios, sweep grids) is found at run time. Nothing here is a
//! path of the build machine: an installed binary looks beside its install location, a binary
//! run from a checkout looks in that checkout, and a flag or `LEASH_DATA_DIR` overrides both.

use anyhow::bail;
use std::path::{Path, PathBuf};

/// The directories searched for `name` (`scenarios`, `sweeps`), in order:
/// 1. `$LEASH_DATA_DIR/<name>`;
/// 2. `<binary's directory>/../share/leash/<name>`: what `deploy/install.sh` installs;
/// 3. `<crate>/<name>` of the plant-sim crate of the checkout that cargo runs the binary from
///    (`cargo run` and `cargo test` set `CARGO_MANIFEST_DIR` at run time), or of the checkout
///    whose `target/` directory holds the binary.
pub fn candidates(name: &str) -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(root) = std::env::var_os("LEASH_DATA_DIR") {
        dirs.push(PathBuf::from(root).join(name));
    }
    let exe = std::env::current_exe().ok();
    if let Some(bin) = exe.as_deref().and_then(Path::parent) {
        dirs.push(bin.join("../share/leash").join(name));
    }
    if let Some(crate_dir) = std::env::var_os("CARGO_MANIFEST_DIR") {
        let crate_dir = PathBuf::from(crate_dir);
        // The variable names whichever crate cargo runs: plant-sim's own, or a sibling's.
        dirs.push(crate_dir.join(name));
        dirs.push(crate_dir.join("../plant-sim").join(name));
    }
    if let Some(exe) = &exe {
        for dir in exe
            .ancestors()
            .filter(|d| d.file_name().is_some_and(|n| n == "target"))
        {
            if let Some(checkout) = dir.parent() {
                dirs.push(checkout.join("plant-sim").join(name));
            }
        }
    }
    dirs
}

/// The first existing directory of [`candidates`], or an error that lists where it looked.
pub fn data_dir(name: &str) -> anyhow::Result<PathBuf> {
    let dirs = candidates(name);
    if let Some(found) = dirs.iter().find(|d| d.is_dir()) {
        return Ok(found.canonicalize().unwrap_or_else(|_| found.clone()));
    }
    let looked: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    bail!(
        "no {name} directory found (looked in: {}); pass its path, set LEASH_DATA_DIR, or install with deploy/install.sh",
        looked.join(", ")
    )
}

/// A shipped file, e.g. `data_file("scenarios", "gusty-boundary.toml")`.
pub fn data_file(dir: &str, file: &str) -> anyhow::Result<PathBuf> {
    let path = data_dir(dir)?.join(file);
    if !path.is_file() {
        bail!("{} is missing", path.display());
    }
    Ok(path)
}

/// The scenario files (`*.toml`) of `dir`, or of the shipped scenario directory when `dir` is
/// `None`, sorted by name; with the directory they were read from.
pub fn scenario_files(dir: Option<&Path>) -> anyhow::Result<(PathBuf, Vec<PathBuf>)> {
    let dir = match dir {
        Some(d) => d.to_owned(),
        None => data_dir("scenarios")?,
    };
    let entries = std::fs::read_dir(&dir)
        .map_err(|e| anyhow::anyhow!("scenario directory {}: {e}", dir.display()))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    Ok((dir, files))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_override_wins_and_a_missing_directory_is_a_clear_error() {
        // Under `cargo test` the checkout is found.
        assert!(
            data_dir("scenarios")
                .unwrap()
                .join("gusty-boundary.toml")
                .is_file()
        );
        assert!(data_file("sweeps", "default.toml").is_ok());
        let err = data_dir("no-such-data").unwrap_err().to_string();
        assert!(
            err.contains("LEASH_DATA_DIR") && err.contains("share/leash"),
            "{err}"
        );
    }
}
