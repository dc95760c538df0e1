//! One log stream for the Leash binaries: `tracing` to stderr, with iceoryx2's own messages
//! routed into it (client-sdk's `iceoryx2-tracing` feature), plain text unless stderr is a
//! terminal (journald and log files get no ANSI colours).

use std::io::IsTerminal;

/// Installs the subscriber: `RUST_LOG` if set, else `default_filter` (e.g. `"info"`); iceoryx2
/// at error level unless `IOX2_LOG_LEVEL` says otherwise (its warnings include "No config file
/// was loaded" at every start, which says nothing about the vehicle).
pub fn init(default_filter: &str) {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}
