//! The pure filter stays pure: an autopilot that embeds `leash-filter` links no IPC stack, no
//! command-line parser, no log subscriber, no service-manager glue and no latency histogram.
//! Asks cargo for the resolved normal-dependency tree, as `cargo tree -p leash-filter -e normal`
//! prints it, with the default features and with every feature.

use std::process::Command;

/// Crates that belong to the daemon around the filter, never to the filter.
const FORBIDDEN: &[&str] = &[
    "iceoryx2",
    "iceoryx2-cal",
    "iceoryx2-bb-posix",
    "clap",
    "tracing-subscriber",
    "sd-notify",
    "hdrhistogram",
    // Clarabel's default `serde` feature brings these; nothing of ours uses them.
    "serde_json",
    "serde-big-array",
];

fn tree(package: &str, extra: &[&str]) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml");
    let out = Command::new(cargo)
        .args([
            "tree",
            "--offline",
            "--manifest-path",
            manifest,
            "-p",
            package,
        ])
        .args(["-e", "normal", "--prefix", "none", "--format", "{p}"])
        .args(extra)
        .output()
        .expect("run cargo tree");
    assert!(
        out.status.success(),
        "cargo tree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

fn assert_pure(crates: &[String], what: &str) {
    let found: Vec<&str> = FORBIDDEN
        .iter()
        .copied()
        .filter(|f| crates.iter().any(|c| c == f))
        .collect();
    assert!(
        found.is_empty(),
        "{what} links {found:?}; the tree was:\n{}",
        crates.join("\n")
    );
}

#[test]
fn leash_filter_links_no_service_crates() {
    let crates = tree("leash-filter", &[]);
    // The check sees a real tree: the filter's own dependencies are in it.
    for needed in [
        "leash-filter",
        "leash-contract",
        "nalgebra",
        "clarabel",
        "serde",
        "thiserror",
    ] {
        assert!(
            crates.iter().any(|c| c == needed),
            "{needed} missing from:\n{crates:?}"
        );
    }
    assert_pure(&crates, "leash-filter");
    assert!(
        !crates.iter().any(|c| c == "toml"),
        "toml is the opt-in `toml` feature"
    );
}

#[test]
fn leash_filter_with_every_feature_links_no_service_crates() {
    let crates = tree("leash-filter", &["--all-features"]);
    assert!(crates.iter().any(|c| c == "toml"));
    assert_pure(&crates, "leash-filter --all-features");
}

#[test]
fn the_contract_alone_links_no_transport() {
    let crates = tree("leash-contract", &[]);
    assert_pure(&crates, "leash-contract");
    // The check can fail: the contract with its transport feature does link iceoryx2.
    let with_transport = tree("leash-contract", &["--features", "iceoryx2"]);
    assert!(with_transport.iter().any(|c| c == "iceoryx2"));
}
