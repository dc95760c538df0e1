//! `client-sdk/include/leash.h` is what cbindgen generates from the C API and the contract
//! today: the test fails when the committed header is stale. `LEASH_BLESS=1 cargo test -p
//! leash-c --test header` rewrites it.

use std::path::Path;

#[test]
fn the_committed_header_is_current() {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")).unwrap();
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_crate(crate_dir)
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header")
        .write(&mut generated);
    let generated = String::from_utf8(generated).unwrap();
    let path = crate_dir.join("../include/leash.h");
    if std::env::var_os("LEASH_BLESS").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "client-sdk/include/leash.h is stale: run LEASH_BLESS=1 cargo test -p leash-c --test header"
    );
    // The header speaks the contract: the structs, the status codes and the entry points.
    for needle in [
        "LeashVehicleState",
        "LeashFilteredCommand",
        "LEASH_STATUS_DAEMON_UNAVAILABLE",
        "LEASH_COMMAND_STATUS_FALLBACK",
        "leash_client_create",
        "leash_client_filter",
        "leash_client_destroy",
        "leash_last_error",
        "LEASH_CONTRACT_VERSION 2",
    ] {
        assert!(
            generated.contains(needle),
            "{needle} missing from the header"
        );
    }
}
