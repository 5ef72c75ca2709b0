//! What every ntm binary shares at its edge: flag validation errors and logging.

/// A flag value that cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("--{flag}: {detail}")]
pub struct InvalidArg {
    /// The flag.
    pub flag: &'static str,
    /// Why.
    pub detail: String,
}

/// `v` if it is a finite positive number, else an [`InvalidArg`] for `flag`.
pub fn positive(flag: &'static str, v: f64) -> Result<f64, InvalidArg> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(InvalidArg { flag, detail: format!("{v} is not a positive number") })
    }
}

/// Logs to stderr, filtered by `RUST_LOG` (default: info, Zenoh's own at warn).
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
}
